"""The hard planner over a batch: the engine of ``rollout`` (docs/design.md).

Each planner step is split (``planner.prelude`` / ``planner.select``): the cheap prelude
decides for every scenario whether v_nom is safe; only the scenarios where it is not
need the candidate grid. Under ``vmap`` a ``cond`` would evaluate the grid for all of
them, so the engine compacts instead, in two passes:

1. **Obstacle pairs.** V_forb is a union over the risk set, so the grid is evaluated
   per (scenario, obstacle) pair, only for the pairs whose scenario needs the grid and
   whose obstacle is in I_risk (usually 1–2 of 3 slots). The pairs are gathered into
   rounds of ``capacity × N`` slots; each pair's V_obs is OR-ed into the scenario's
   V_forb. With the VO screen (``vo.screen_applies``) a pair is first decided without
   the end-point iteration (``vo.screened_forbidden``); the few pairs with a candidate
   the bounds leave undecided are evaluated exactly (``vo.obstacle_forbidden``),
   compacted again within the round.
2. **Selection.** The scenarios that need the grid are gathered into rounds of
   ``capacity`` slots and run ``planner.select`` on their V_forb.

Both passes are exact for any capacity: every scenario's decision is the one of
``planner.plan_step`` (tests/sim/test_regression.py), and it does not depend on which
other scenarios share the batch.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ttavo_jax.core.types import Config, Observation, Params, PlannerMemory
from ttavo_jax.planners.tta_vo.planner import (
    Prelude,
    finish,
    prelude,
    select,
    window_components,
)
from ttavo_jax.planners.tta_vo.vo import (
    PairGeometry,
    obstacle_forbidden,
    screen_applies,
    screened_forbidden,
)

FALLBACK_SLOTS = 16  # pairs per round of the exact evaluation of undecided pairs


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BatchPlan:
    """The hard planner's decisions for a batch of B scenarios (leading axis B).

    Attributes:
        pre: the :class:`planner.Prelude` of every scenario.
        velocity_cmd: (B, 2) m/s; heading_cmd: (B,) rad; speed_cmd: (B,) m/s.
        mode: (B,) int32.
        pre_empty: (B,) bool, V_pre empty (False where v_nom was safe).
        window_overflow: (B,) bool.
    """

    pre: Prelude
    velocity_cmd: jax.Array
    heading_cmd: jax.Array
    speed_cmd: jax.Array
    mode: jax.Array
    pre_empty: jax.Array
    window_overflow: jax.Array

    # What ``loop.closed_loop_step`` reads of a plan.
    tether_length = property(lambda self: self.pre.tether_length)
    distance_3d = property(lambda self: self.pre.distance_3d)
    d_xy = property(lambda self: self.pre.d_xy)
    r_disc = property(lambda self: self.pre.r_disc)


def _take(tree, index):
    return jax.tree.map(lambda x: x[index], tree)


def _compaction_order(mask: jax.Array, capacity: int) -> tuple[jax.Array, jax.Array]:
    """Indices of ``mask``'s True entries in order, padded with out-of-range indices
    (``mask.size``) to ``mask.size + capacity``, and their count.

    A prefix sum and one scatter: ~10× cheaper than a stable argsort on XLA's CPU.
    """
    size = mask.shape[0]
    position = jnp.cumsum(mask, dtype=jnp.int32) - 1
    order = jnp.full(size + capacity, size, jnp.int32)
    index = jnp.arange(size, dtype=jnp.int32)
    order = order.at[jnp.where(mask, position, size + capacity)].set(index, mode="drop")
    return order, position[-1] + 1


def _rounds(order, count, capacity, size, body, init):
    """``fori_loop`` over the rounds of ``capacity`` compacted indices.

    ``body(src, valid, acc)`` gets the in-range indices (capacity,) and their validity.
    """

    def round_body(r, acc):
        start = r * capacity
        sel = jax.lax.dynamic_slice(order, (start,), (capacity,))
        valid = start + jnp.arange(capacity) < count
        return body(jnp.minimum(sel, size - 1), valid, acc)

    return jax.lax.fori_loop(0, (count + capacity - 1) // capacity, round_body, init)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Windows:
    """The candidate windows of the scenarios that need the grid, one row each, in
    compacted order (row = position among them; ``window_components``)."""

    vx: jax.Array  # (R, n_c·n_u) m/s
    vy: jax.Array  # (R, n_c·n_u) m/s
    index: jax.Array  # (R, n_c) int32, fan positions
    admissible: jax.Array  # (R, n_c) bool
    overflow: jax.Array  # (R,) bool


def _windows(config, params, memory, pre, order, count, capacity):
    """:class:`Windows` of the compacted scenarios ``order[:count]``, R = B + capacity
    rows (rows past ``count`` are zeros)."""
    batch = pre.heading_nom.shape[0]
    one = functools.partial(window_components, config)
    shapes = jax.eval_shape(
        jax.vmap(one), _take(params, order[:1]), pre.heading_nom[:1], pre.v_nom[:1, 0]
    )
    rows = batch + capacity
    init = Windows(*(jnp.zeros((rows,) + x.shape[1:], x.dtype) for x in shapes))
    window_b = jax.vmap(one)

    def body(r, tables):
        src = jnp.minimum(
            jax.lax.dynamic_slice(order, (r * capacity,), (capacity,)), batch - 1
        )
        new = Windows(
            *window_b(_take(params, src), pre.heading_nom[src], memory.heading_cmd[src])
        )
        return jax.tree.map(
            lambda t, x: jax.lax.dynamic_update_slice_in_dim(t, x, r * capacity, 0),
            tables,
            new,
        )

    return jax.lax.fori_loop(0, (count + capacity - 1) // capacity, body, init)


def pair_geometry(obs: Observation, pre: Prelude, scenario, slot) -> PairGeometry:
    """The (scenario, obstacle) pairs' slot geometry; ``scenario``, ``slot``: (P,)."""
    ob = obs.obstacles
    return PairGeometry(
        pre.r0[scenario, slot],
        pre.a[scenario, slot],
        pre.b[scenario, slot],
        pre.sd0[scenario, slot],
        pre.r_disc[scenario, slot],
        ob.velocity[scenario, slot],
        ob.heading[scenario, slot],
    )


def _pair_forbidden(config, params, obs, pre, windows, position, capacity):
    """V_forb (R, n_c·n_u) by row of ``windows`` (module doc, 1).

    Also the smallest clearance over I_risk (R, n_c·n_u) for
    ``emergency = "max-clearance"``, else None. ``position``: (B,) row of each
    scenario that needs the grid.
    """
    batch, n_slots = pre.in_risk.shape
    size = batch * n_slots
    rows = windows.vx.shape[0]
    need = ((~pre.nominal_safe)[:, None] & pre.in_risk).reshape(-1)
    screen = screen_applies(config)
    keep_clearance = config.emergency == "max-clearance"
    forb0 = jnp.zeros(windows.vx.shape, jnp.uint8)
    worst0 = jnp.full(windows.vx.shape, jnp.inf, windows.vx.dtype)
    screened = jax.vmap(functools.partial(screened_forbidden, config))
    exact = jax.vmap(functools.partial(obstacle_forbidden, config))

    def inputs(src, valid):
        scenario, slot = src // n_slots, src % n_slots
        row = position[scenario]
        args = (
            _take(params, scenario),
            pair_geometry(obs, pre, scenario, slot),
            windows.vx[row],
            windows.vy[row],
        )
        return jnp.where(valid, row, rows), args  # out of range: dropped

    def exact_body(src, valid, acc):
        forb_acc, worst_acc = acc
        dst, args = inputs(src, valid)
        forb, clear = exact(*args)
        forb_acc = forb_acc.at[dst].max(forb.astype(jnp.uint8), mode="drop")
        if keep_clearance:
            worst_acc = worst_acc.at[dst].min(clear, mode="drop")
        return forb_acc, worst_acc

    if not screen:
        order, count = _compaction_order(need, capacity)
        forb, worst = _rounds(order, count, capacity, size, exact_body, (forb0, worst0))
        return forb.astype(bool), (worst if keep_clearance else None)

    def screen_body(src, valid, acc):
        forb_acc, open_acc = acc
        dst, args = inputs(src, valid)
        forb, undecided = screened(*args)
        forb_acc = forb_acc.at[dst].max(forb.astype(jnp.uint8), mode="drop")
        # Pairs with an undecided candidate: evaluated exactly below. The exact V_obs
        # contains the screened one, so OR-ing it in gives the exact V_forb.
        open_acc = open_acc.at[jnp.where(valid, src, size)].set(
            jnp.any(undecided, axis=1), mode="drop"
        )
        return forb_acc, open_acc

    order, count = _compaction_order(need, capacity)
    forb, pair_open = _rounds(
        order, count, capacity, size, screen_body, (forb0, jnp.zeros(size, bool))
    )

    def fallback_body(src, valid, forb_acc):
        return exact_body(src, valid, (forb_acc, None))[0]

    slots = min(FALLBACK_SLOTS, size)
    order, count = _compaction_order(pair_open, slots)
    forb = _rounds(order, count, slots, size, fallback_body, forb)
    return forb.astype(bool), None


def _compacted_evasion(config, params, obs, memory, pre, capacity: int):
    """Evasive velocity (B, 2), has_choice, pre_empty, window_overflow (B,) for the
    scenarios whose v_nom is forbidden, zeros elsewhere (module docstring)."""
    need = ~pre.nominal_safe
    batch = need.shape[0]
    order, count = _compaction_order(need, capacity)
    position = jnp.cumsum(need, dtype=jnp.int32) - 1
    windows = _windows(config, params, memory, pre, order, count, capacity)
    forb, worst = _pair_forbidden(config, params, obs, pre, windows, position, capacity)
    # Built from per-scenario arrays so that, under shard_map, they vary like them.
    init = (
        jnp.zeros_like(pre.v_nom),
        jnp.zeros_like(need),
        jnp.zeros_like(need),
        jnp.zeros_like(need),
    )

    def one(params, obs, pre, window, forb, worst):
        return select(config, params, obs, pre, window, forb, worst)

    select_b = jax.vmap(one)

    def body(r, acc):
        start = r * capacity
        sel = jax.lax.dynamic_slice(order, (start,), (capacity,))
        valid = start + jnp.arange(capacity) < count
        src = jnp.minimum(sel, batch - 1)
        block = functools.partial(
            jax.lax.dynamic_slice_in_dim, start_index=start, slice_size=capacity
        )
        window = jax.tree.map(block, windows)
        ev = select_b(
            _take(params, src),
            _take(obs, src),
            _take(pre, src),
            (window.vx, window.vy, window.index, window.admissible, window.overflow),
            block(forb),
            None if worst is None else block(worst),
        )
        dst = jnp.where(valid, sel, batch)  # out of range: dropped
        values = (ev.velocity, ev.has_choice, ev.pre_empty, ev.window_overflow)
        return tuple(
            a.at[dst].set(v, mode="drop") for a, v in zip(acc, values, strict=True)
        )

    return jax.lax.fori_loop(0, (count + capacity - 1) // capacity, body, init)


def batch_planner(config: Config, params: Params, dt: jax.Array, capacity: int):
    """The hard planner over a batch, as ``loop.closed_loop_step``'s ``plan_fn``.

    Prelude for every scenario, the candidate grid only where v_nom is forbidden
    (module docstring), then ``planner.finish``.
    """
    prelude_b = jax.vmap(functools.partial(prelude, config))

    def plan(
        obs: Observation, memory: PlannerMemory
    ) -> tuple[BatchPlan, PlannerMemory]:
        pre = prelude_b(params, obs, memory, dt)
        ev_v, has_choice, pre_empty, overflow = _compacted_evasion(
            config, params, obs, memory, pre, capacity
        )
        v_cmd, heading_cmd, speed_cmd, mode, next_memory = jax.vmap(finish)(
            pre, ev_v, has_choice, memory
        )
        out = BatchPlan(pre, v_cmd, heading_cmd, speed_cmd, mode, pre_empty, overflow)
        return out, next_memory

    return plan
