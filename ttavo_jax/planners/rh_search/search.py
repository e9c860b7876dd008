"""Receding-horizon maneuver search: the ``rh-search`` planner (docs/rh_search.md).

Not TTA-VO: instead of one step of velocity selection over an 8.5 s VO it re-plans every
``replan_period`` seconds by simulating candidate maneuvers over ``rh_horizon`` seconds
(``RH_SAMPLES`` coarse samples) and scoring each with the metrics' own d_bd / m_tet
code (docs/method.md §6). Between re-plans it tracks the chosen maneuver. Everything
is predicted from the :class:`Observation` only:

* obstacles at constant velocity from their observed (noisy) position and velocity;
* the HROV at constant velocity from its observed position and velocity;
* the USV by the tracking law below, kinematic, speed ≤ ``speed_max``, plus the
  current estimated from its observed ground velocity (:func:`estimate_current`).

A maneuver has two phases: a target point (an offset, world frame, from the HROV, or a
fixed anchor: "wait") until its switch time, then a second offset from the HROV
(one-phase maneuvers never switch). The tracking law is v = v_feed + k·(target − p)
− current, clipped to ``speed_max`` (v_feed = the HROV velocity for offsets, 0 for an
anchor). Each maneuver's tether schedule is the shortest one within the release and
recovery rates that keeps L ≥ d_UH + ``TETHER_SLACK`` wherever the rates allow
(:func:`tether_plan`).

Candidates: a fixed set (:func:`candidates`), then ``rh_refine`` rounds of
perturbations around the best (two-phase maneuvers, finer offsets). Selection: the
largest predicted margin min(d_bd,min, 40·(m_tet,min − slack/2)), capped at
``rh_margin_cap`` (so that safe-enough candidates tie), within ``MARGIN_TOL``; among
those the lowest tracking cost (mean predicted d_xy, plus ``rh_switch_cost`` for
leaving the current maneuver).

One scenario per call (:func:`rh_plan`); :func:`rh_batch_planner` maps it over a batch
as ``loop.closed_loop_step``'s ``plan_fn`` and skips the candidate search on the steps
where no scenario re-plans.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.envelope import tether_radius
from ttavo_jax.core.geometry import safe_norm, unit
from ttavo_jax.core.guidance import los_nominal
from ttavo_jax.core.types import (
    MODE_EVASIVE,
    MODE_NOMINAL,
    Config,
    Observation,
    Params,
)
from ttavo_jax.planners.rh_search import refine as rh_refine
from ttavo_jax.planners.rh_search.score import (
    PathScore,
    domain_minima,
    path_distances,
    score_path,
    score_pool,
)

RH_SAMPLES = 61  # coarse samples over the horizon (step rh_horizon / 60), static
OFFSET_RADII = (8.0, 15.0, 25.0, 35.0, 50.0, 70.0)  # m, polar grid of offsets
OFFSET_ANGLES = 16  # directions per radius, in the route frame
TETHER_SLACK = 0.3  # m, L − d_UH kept where the rates allow
MARGIN_TOL = 0.25  # m, margins within this of the best tie
NEVER = 1e9  # s, "time since the last re-plan" before the first one
CURRENT_TIME_S = 5.0  # s, low-pass time constant of the current estimate
CURRENT_MAX = 0.5  # m/s, bound on the current estimate


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RhMemory:
    """The planner's carry: the loop's memory fields plus the chosen maneuver.

    Attributes:
        tether_length: () m, L_tet^{t−Δt}.
        heading_cmd: () rad, ψ_cmd^{t−Δt}.
        separation_dir: (2,) unused by rh-search (kept for the loop's memory layout).
        offset: (2,) m, target offset from the HROV (world frame), first phase.
        anchor: (2,) m, first-phase target point when ``anchored``.
        anchored: () 1.0 → track ``anchor`` ("wait"); 0.0 → HROV + ``offset``.
        offset2: (2,) m, second-phase offset from the HROV.
        switch_in: () s, time until the second phase (≤ 0: in it; ``NEVER``: none).
        velocity_cmd: (2,) m/s, the last water-relative velocity command.
        current: (2,) m/s, the current estimated from the observations
            (:func:`estimate_current`).
        since_replan: () s, time since the last re-plan.
    """

    tether_length: jax.Array
    heading_cmd: jax.Array
    separation_dir: jax.Array
    offset: jax.Array
    anchor: jax.Array
    anchored: jax.Array
    offset2: jax.Array
    switch_in: jax.Array
    velocity_cmd: jax.Array
    current: jax.Array
    since_replan: jax.Array

    @classmethod
    def initial(cls, params: Params, route_direction: ArrayLike) -> RhMemory:
        """L = L0, ψ_cmd = route direction, track the HROV, re-plan at step 0."""
        route = jnp.asarray(route_direction)
        zero2 = jnp.zeros_like(route)
        length = jnp.asarray(params.tether_length_nominal)
        return cls(
            tether_length=length,
            heading_cmd=jnp.arctan2(route[1], route[0]),
            separation_dir=-route,
            offset=zero2,
            anchor=zero2,
            anchored=jnp.zeros_like(length),
            offset2=zero2,
            switch_in=jnp.full_like(length, NEVER),
            velocity_cmd=zero2,
            current=zero2,
            since_replan=jnp.full_like(length, NEVER),
        )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RhPlan:
    """One rh-search step's output; the attributes the loop and the recorder read.

    ``pre`` is the plan itself, so ``plan.pre.v_nom`` etc. read as for the hard
    planner's :class:`sim.batch_planner.BatchPlan`.
    """

    velocity_cmd: jax.Array  # (2,) m/s, water-relative command
    heading_cmd: jax.Array  # () rad
    speed_cmd: jax.Array  # () m/s, ≤ speed_max
    tether_length: jax.Array  # () m, L_tet^t
    distance_3d: jax.Array  # () m, d_UH
    d_xy: jax.Array  # () m
    r_disc: jax.Array  # (N,) m, tether-aware radius from L_prev (metrics)
    mode: jax.Array  # () int32, 0 tracking the HROV, 1 any other maneuver
    release: jax.Array  # () bool, L_tet^t > L_prev
    v_nom: jax.Array  # (2,) m/s, LOS nominal velocity (recorded only)
    in_risk: jax.Array  # (N,) bool, obstacles whose predicted d_bd ≤ the cap
    pre_empty: jax.Array  # () bool, no candidate with a positive predicted margin
    window_overflow: jax.Array  # () bool, always False

    pre = property(lambda self: self)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Maneuvers:
    """C candidate maneuvers (leading axis C; see :class:`RhMemory` for the fields).

    A maneuver tracks its first target (``offset`` from the HROV, or ``anchor`` when
    ``anchored``) until ``switch`` seconds from now, then HROV + ``offset2``.
    """

    offset: jax.Array  # (C, 2) m
    anchor: jax.Array  # (C, 2) m
    anchored: jax.Array  # (C,)
    offset2: jax.Array  # (C, 2) m
    switch: jax.Array  # (C,) s from now; NEVER for one-phase maneuvers


def candidates(obs: Observation, memory: RhMemory) -> Maneuvers:
    """The candidate set: keep, track, wait, hold the current offset, polar grid.

    Index 0 is the current maneuver (the only one without the switch cost). The polar
    grid is laid out in the route frame (angle 0 ahead of the HROV, ±90° port and
    starboard, 180° falling back behind it).
    """
    usv_xy, hrov_xy = obs.usv_position[:2], obs.hrov_position[:2]
    dtype = usv_xy.dtype
    route_angle = jnp.arctan2(obs.route_direction[1], obs.route_direction[0])
    angles = route_angle + 2 * jnp.pi * jnp.arange(OFFSET_ANGLES, dtype=dtype) / (
        OFFSET_ANGLES
    )
    radii = jnp.asarray(OFFSET_RADII, dtype)
    grid = (radii[:, None, None] * unit(angles)[None]).reshape(-1, 2)
    special = jnp.stack(
        [memory.offset, jnp.zeros(2, dtype), jnp.zeros(2, dtype), usv_xy - hrov_xy]
    )
    offset = jnp.concatenate([special, grid])
    n = offset.shape[0]
    anchor = jnp.broadcast_to(usv_xy, (n, 2)).at[0].set(memory.anchor)
    anchored = jnp.zeros(n, dtype).at[0].set(memory.anchored).at[2].set(1.0)
    offset2 = offset.at[0].set(memory.offset2)
    switch = jnp.full(n, NEVER, dtype).at[0].set(memory.switch_in)
    return Maneuvers(offset, anchor, anchored, offset2, switch)


def track_velocity(
    params: Params,
    position: jax.Array,
    hrov_xy: jax.Array,
    hrov_velocity: jax.Array,
    m: Maneuvers,
    elapsed: ArrayLike,
    current: jax.Array,
) -> jax.Array:
    """(2,) m/s, the water-relative command of the tracking law.

    Desired ground velocity v_feed + k·(target − p), minus the estimated ``current``,
    clipped to ``speed_max``. ``m`` is one maneuver (no leading axis); ``elapsed`` s
    from the plan's start selects its phase (the second from ``m.switch`` on).
    """
    second = elapsed >= m.switch
    wait = (m.anchored > 0.5) & ~second
    target = jnp.where(wait, m.anchor, hrov_xy + jnp.where(second, m.offset2, m.offset))
    feed = jnp.where(wait, 0.0, 1.0) * hrov_velocity
    desired = feed + params.rh_tracking_gain * (target - position) - current
    speed = safe_norm(desired)
    scale = jnp.minimum(1.0, params.speed_max / jnp.maximum(speed, 1e-9))
    return desired * scale


def predict_path(
    params: Params, obs: Observation, m: Maneuvers, current: ArrayLike = 0.0
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Predicted USV and HROV positions of one maneuver at the coarse samples.

    The USV moves with its command plus the estimated ``current`` (2,) m/s.

    Returns:
        t (J,) s from now, USV xy (J, 2) m, HROV xy (J, 2) m; J = ``RH_SAMPLES``,
        sample 0 is the observed state.
    """
    dtype = obs.usv_position.dtype
    h = params.rh_horizon / (RH_SAMPLES - 1)
    t = h * jnp.arange(RH_SAMPLES, dtype=dtype)
    hrov = obs.hrov_position[:2] + t[:, None] * obs.hrov_velocity
    current = jnp.broadcast_to(jnp.asarray(current, dtype), (2,))
    # The tracking law of :func:`track_velocity`, the same operations on separate x
    # and y components: a (…, 2) carry keeps XLA's CPU code from vectorising over
    # the candidates (docs/results/performance.md, "rh-search cost, second pass").
    gain, feed = params.rh_tracking_gain, obs.hrov_velocity
    split = [
        (m.anchor[i], m.offset[i], m.offset2[i], feed[i], current[i]) for i in (0, 1)
    ]

    def step(p, inputs):
        hrov_x, hrov_y, t_j = inputs
        second = t_j >= m.switch
        wait = (m.anchored > 0.5) & ~second
        desired = []
        for (anchor, offset, offset2, v_feed, c), p_i, hrov_i in zip(
            split, p, (hrov_x, hrov_y), strict=True
        ):
            phase = jnp.where(second, offset2, offset)
            target = jnp.where(wait, anchor, hrov_i + phase)
            v_i = jnp.where(wait, 0.0, 1.0) * v_feed
            desired.append(v_i + gain * (target - p_i) - c)
        sq = desired[0] * desired[0] + desired[1] * desired[1]
        speed = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
        scale = jnp.minimum(1.0, params.speed_max / jnp.maximum(speed, 1e-9))
        moved = tuple(
            p_i + h * (d_i * scale + c[4])
            for p_i, d_i, c in zip(p, desired, split, strict=True)
        )
        return moved, p

    start = (obs.usv_position[0], obs.usv_position[1])
    _, (x, y) = jax.lax.scan(step, start, (hrov[:, 0], hrov[:, 1], t))
    return t, jnp.stack([x, y], axis=-1), hrov


def tether_plan(
    params: Params, length_prev: jax.Array, distance_3d: jax.Array, dt: ArrayLike
) -> jax.Array:
    """(J,) m, the shortest schedule within the rates with L ≥ d_UH + slack if it can.

    Sample 0 is this step (limits over Δt from L_prev), sample j ≥ 1 is j coarse steps
    of h = rh_horizon / (J − 1) later. Backward: need_j = max_{i ≥ j}(d_UH,i + slack −
    L̇_rel·h·(i − j)), floored at L0. Forward: each sample clipped into the rate window
    of the previous one and to [L0, L_max] (as ``avoid.certificate.tether_schedule``,
    from L_prev instead of L0).
    """
    h = params.rh_horizon / (RH_SAMPLES - 1)
    j = jnp.arange(RH_SAMPLES, dtype=distance_3d.dtype)
    up = params.release_rate * h
    need = jax.lax.cummax(distance_3d + TETHER_SLACK - up * j, reverse=True) + up * j
    need = jnp.maximum(need, params.tether_length_nominal)
    first = command_length(params, length_prev, need[0], dt)

    def step(prev, target):
        lo = jnp.maximum(prev - params.recovery_rate * h, params.tether_length_nominal)
        hi = jnp.minimum(params.tether_length_max, prev + up)
        length = jnp.minimum(jnp.maximum(target, lo), hi)
        return length, length

    _, rest = jax.lax.scan(step, first, need[1:])
    return jnp.concatenate([first[None], rest])


def command_length(
    params: Params, length_prev: jax.Array, need: jax.Array, dt: ArrayLike
) -> jax.Array:
    """() m, ``need`` clipped into this step's window: rates over Δt, [L0, L_max]."""
    lo = jnp.maximum(
        length_prev - params.recovery_rate * dt, params.tether_length_nominal
    )
    hi = jnp.minimum(params.tether_length_max, length_prev + params.release_rate * dt)
    return jnp.minimum(jnp.maximum(need, lo), hi)


def predict_score(
    params: Params, obs: Observation, memory: RhMemory, m: Maneuvers, dt: ArrayLike
) -> PathScore:
    """rh-search's prediction of one maneuver (no leading axis) as a
    :class:`PathScore`: kinematic tracking, constant-velocity HROV, ``tether_plan``."""
    t, usv, hrov = predict_path(params, obs, m, memory.current)
    d_xy, d3 = path_distances(obs, usv, hrov)
    length = tether_plan(params, memory.tether_length, d3, dt)
    return score_path(memory, t, usv, hrov, d_xy, d3, length, TETHER_SLACK)


def choose(
    config: Config,
    params: Params,
    obs: Observation,
    memory: RhMemory,
    dt: ArrayLike,
    predict=predict_score,
) -> tuple[RhMemory, jax.Array, jax.Array]:
    """Re-plan: the new maneuver in ``memory``, best margin (), in-risk mask (N,).

    The fixed candidates are scored (:func:`score_pool` with ``predict``), then
    refined (``rh_refine``) around the best; the selection runs over all of them
    (index 0 stays the current maneuver).
    """
    score = functools.partial(score_pool, config, params, obs, memory, dt=dt)
    score = functools.partial(score, predict=predict)
    pool = candidates(obs, memory)
    margin, paths = score(pool)
    draws = rh_refine.design(margin.dtype)
    for r in range(rh_refine.rounds()):
        order = rh_refine.rank(margin, paths.cost, params.rh_margin_cap)
        new = rh_refine.perturb(
            pool, order, r, obs.hrov_position[:2], params.rh_horizon, draws
        )
        new_margin, new_paths = score(new)
        pool, paths = (
            jax.tree.map(lambda a, b: jnp.concatenate([a, b]), x, y)
            for x, y in ((pool, new), (paths, new_paths))
        )
        margin = jnp.concatenate([margin, new_margin])
    capped = jnp.minimum(margin, params.rh_margin_cap)
    best = jnp.max(capped)
    cost = paths.cost
    switch = jnp.where(jnp.arange(cost.shape[0]) == 0, 0.0, params.rh_switch_cost)
    total = jnp.where(capped >= best - MARGIN_TOL, cost + switch, jnp.inf)
    i = jnp.argmin(total)
    chosen = dataclasses.replace(
        memory,
        offset=pool.offset[i],
        anchor=pool.anchor[i],
        anchored=pool.anchored[i],
        offset2=pool.offset2[i],
        switch_in=pool.switch[i],
    )
    one = jax.tree.map(lambda x: x[i][None], paths)
    d_bd_min = domain_minima(config, params, obs, one, per_obstacle=True)[0]
    return chosen, jnp.max(margin), d_bd_min <= params.rh_margin_cap


def act(
    config: Config,
    params: Params,
    obs: Observation,
    memory: RhMemory,
    dt: ArrayLike,
    best_margin: jax.Array,
    in_risk: jax.Array,
) -> tuple[RhPlan, RhMemory]:
    """Track ``memory``'s maneuver this step; tether from its predicted schedule."""
    usv_xy, hrov_xy = obs.usv_position[:2], obs.hrov_position[:2]
    m = maneuver_of(memory)
    v = track_velocity(
        params, usv_xy, hrov_xy, obs.hrov_velocity, m, 0.0, memory.current
    )
    speed = safe_norm(v)
    heading = jnp.where(speed > 1e-6, jnp.arctan2(v[1], v[0]), memory.heading_cmd)
    _, usv, hrov = predict_path(params, obs, m, memory.current)
    depth = obs.usv_position[2] - obs.hrov_position[2]
    d3_path = jnp.sqrt(jnp.sum((usv - hrov) ** 2, -1) + depth**2)
    length = tether_plan(params, memory.tether_length, d3_path, dt)[0]
    distance_3d = safe_norm(obs.hrov_position - obs.usv_position)
    d_xy = safe_norm(hrov_xy - usv_xy)
    r_disc = tether_radius(config, params, obs, memory.tether_length)
    v_nom, _, _ = los_nominal(
        obs.usv_position, obs.hrov_position, obs.route_direction, params
    )
    second = memory.switch_in <= 0
    current = jnp.where(second, memory.offset2, memory.offset)
    tracking = (second | (memory.anchored < 0.5)) & jnp.all(current == 0)
    plan = RhPlan(
        velocity_cmd=v,
        heading_cmd=heading,
        speed_cmd=speed,
        tether_length=length,
        distance_3d=distance_3d,
        d_xy=d_xy,
        r_disc=r_disc,
        mode=jnp.where(tracking, MODE_NOMINAL, MODE_EVASIVE).astype(jnp.int32),
        release=length > memory.tether_length,
        v_nom=v_nom,
        in_risk=in_risk,
        pre_empty=best_margin <= 0,
        window_overflow=jnp.zeros((), bool),
    )
    nxt = dataclasses.replace(
        memory,
        tether_length=length,
        heading_cmd=heading,
        switch_in=memory.switch_in - dt,
        velocity_cmd=v,
    )
    return plan, nxt


def maneuver_of(memory: RhMemory) -> Maneuvers:
    """The memory's maneuver as one :class:`Maneuvers` entry (no leading axis)."""
    return Maneuvers(
        memory.offset, memory.anchor, memory.anchored, memory.offset2, memory.switch_in
    )


def estimate_current(obs: Observation, memory: RhMemory, dt: ArrayLike) -> RhMemory:
    """``memory`` with its current estimate updated from this step's observation.

    The observed USV ground velocity minus the last water-relative command is the
    current (exactly so for the kinematic model; the first-order lags add a transient
    error): low-pass filtered with ``CURRENT_TIME_S`` and bounded by ``CURRENT_MAX``.
    """
    seen = obs.usv_velocity - memory.velocity_cmd
    gain = jnp.minimum(1.0, dt / CURRENT_TIME_S)
    current = memory.current + gain * (seen - memory.current)
    norm = safe_norm(current)
    current = current * jnp.minimum(1.0, CURRENT_MAX / jnp.maximum(norm, 1e-9))
    return dataclasses.replace(memory, current=current)


def due(params: Params, memory: RhMemory, dt: ArrayLike) -> jax.Array:
    """() bool, a re-plan is due at this step (half a step of round-off allowed)."""
    return memory.since_replan + 0.5 * dt >= params.replan_period


def rh_plan(
    config: Config, params: Params, obs: Observation, memory: RhMemory, dt: ArrayLike
) -> tuple[RhPlan, RhMemory]:
    """One rh-search step, one scenario: re-plan when due, then track."""
    memory = estimate_current(obs, memory, dt)
    now = due(params, memory, dt)
    chosen, best, in_risk = choose(config, params, obs, memory, dt)
    memory = _select(now, chosen, memory)
    memory = dataclasses.replace(
        memory, since_replan=jnp.where(now, dt, memory.since_replan + dt)
    )
    return act(config, params, obs, memory, dt, best, in_risk)


def _select(flag, a, b):
    return jax.tree.map(lambda x, y: jnp.where(flag, x, y), a, b)


def rh_batch_planner(config: Config, params: Params, dt: jax.Array):
    """``rh_plan`` over a batch (leading B) as ``loop.closed_loop_step``'s ``plan_fn``.

    The candidate search runs only on the steps where some scenario re-plans (a
    ``lax.cond`` on the batch); each scenario's result does not depend on the batch.
    """

    def plan(obs: Observation, memory: RhMemory) -> tuple[RhPlan, RhMemory]:
        memory = jax.vmap(estimate_current)(obs, memory, dt)
        now = jax.vmap(due)(params, memory, dt)
        n = obs.obstacles.active.shape
        dtype = obs.usv_position.dtype

        def search():
            return jax.vmap(functools.partial(choose, config))(params, obs, memory, dt)

        def skip():
            return memory, jnp.full(n[:1], jnp.inf, dtype), jnp.zeros(n, bool)

        chosen, best, in_risk = jax.lax.cond(jnp.any(now), search, skip)
        new = jax.vmap(_select)(now, chosen, memory)
        since = jnp.where(now, dt, memory.since_replan + dt)
        new = dataclasses.replace(new, since_replan=since)
        best = jnp.where(now, best, jnp.inf)
        in_risk = in_risk & now[:, None]
        return jax.vmap(functools.partial(act, config))(
            params, obs, new, dt, best, in_risk
        )

    return plan
