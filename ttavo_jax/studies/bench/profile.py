"""Per-part profile of one simulator step, its operation count and a roofline
(``ttavo bench --profile``).

Each part of a step (observe, prelude and its pieces, the compacted evade and one
round of each of its parts, finish, metrics, the vehicle update, and the whole step in
one jit) is jitted and vmapped on its own and timed on a batch of recorded closed-loop
states (:func:`ttavo_jax.studies.bench.inputs.recorded_states`). The evade parts are
those of the engine (:mod:`ttavo_jax.planners.tta_vo.batch`): the candidate window of a
scenario whose v_nom is forbidden, the VO screen of one (scenario, in-risk obstacle)
pair, the exact VO of a pair the screen leaves undecided, and the selection. The
elementwise operations of each part are counted on its jaxpr
(:mod:`.roofline`, cross-checked with XLA's cost analysis) and summed per
scenario-step, each evade part weighted by how often the engine runs it on the
profiled batch (:func:`call_weights`), into a compute bound.
"""

from __future__ import annotations

import functools
import os
import statistics
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.loop import observe
from ttavo_jax.core.metrics import RunMetrics, step_metrics
from ttavo_jax.core.types import Config
from ttavo_jax.core.usv3dof import Dof3State
from ttavo_jax.core.vehicles import UsvState, usv_step
from ttavo_jax.planners.tta_vo.batch import (
    FALLBACK_SLOTS,
    _compacted_evasion,
    batch_planner,
    pair_geometry,
)
from ttavo_jax.planners.tta_vo.planner import (
    finish,
    planner_radius,
    prelude,
    select,
    window_components,
)
from ttavo_jax.planners.tta_vo.vo import (
    forbidden,
    obstacle_forbidden,
    obstacle_frames,
    risk_set,
    screen_applies,
    screened_forbidden,
    velocity_clearance,
)
from ttavo_jax.studies.bench.defaults import (
    DEFAULT_SEED,
    DEFAULT_STEPS,
    NUMPY_SCENARIOS,
    PROFILE_BATCH,
)
from ttavo_jax.studies.bench.inputs import StateBatch, recorded_states
from ttavo_jax.studies.bench.roofline import (
    FLOP_CATEGORIES,
    LANES_PER_CYCLE,
    bound_s,
    count_ops,
    cpu_ghz,
    xla_flops,
)
from ttavo_jax.studies.bench.throughput import (
    capacity_for,
    machine_info,
    time_function,
)

PROFILE_ROUNDS = 3  # interleaved timing rounds of the profile
NAME_WIDTH = 42  # printed tables: the longest part name and a space

# --------------------------------------------------------------------------------------
# The parts of one step.


# Names of the parts that time one compaction round of the engine
# (planners/tta_vo/batch.py), and what one call of each covers.
WINDOW = "evade/window (per scenario)"
SCREEN = "evade/pair VO screen (per pair)"
EXACT = "evade/pair VO exact (per undecided pair)"
SELECTION = "evade/selection (per scenario)"
ROUND_PARTS = (WINDOW, SCREEN, EXACT, SELECTION)


def _part_functions(config: Config) -> dict[str, tuple[Callable, tuple[str, ...]]]:
    """Per-scenario (or per-pair) function of each part and the names of its inputs
    (:func:`_step_inputs`); ``r_*``: one compaction round of scenarios, ``p_*``: of
    (scenario, in-risk obstacle) pairs, ``u_*``: of undecided pairs."""

    def nominal_vo(params, obs, pre):
        ob, usv_xy = obs.obstacles, obs.usv_position[:2]
        in_risk = risk_set(config, params, ob, usv_xy, pre.sd0, pre.r_disc)
        clear = velocity_clearance(
            config, params, ob, pre.r0, pre.a, pre.b, pre.sd0, pre.r_disc, pre.v_nom
        )
        return forbidden(config, clear, in_risk)

    def window(params, pre, memory):
        return window_components(config, params, pre.heading_nom, memory.heading_cmd)

    def selection(params, obs, pre, window, forb, worst):
        return select(config, params, obs, pre, window, forb, worst)

    pair = ("params", "geometry", "vx", "vy")
    return {
        "observe": (observe, ("scenario", "usv", "t", "k")),
        "prelude": (
            functools.partial(prelude, config),
            ("params", "obs", "memory", "dt"),
        ),
        "prelude/envelope r_disc": (
            lambda params, obs, memory: planner_radius(
                config, params, obs, memory.tether_length
            ),
            ("params", "obs", "memory"),
        ),
        "prelude/obstacle frames, sd0": (
            lambda obs: obstacle_frames(obs.obstacles, obs.usv_position[:2]),
            ("obs",),
        ),
        "prelude/v_nom VO": (nominal_vo, ("params", "obs", "pre")),
        WINDOW: (window, ("r_params", "r_pre", "r_memory")),
        SCREEN: (_pair_part(config, screened_forbidden), tuple("p_" + k for k in pair)),
        EXACT: (_pair_part(config, obstacle_forbidden), tuple("u_" + k for k in pair)),
        SELECTION: (
            selection,
            ("r_params", "r_obs", "r_pre", "r_window", "r_forb", "r_worst"),
        ),
        "finish": (finish, ("pre", "ev_velocity", "has_choice", "memory")),
        "metrics": (
            _metrics_part,
            ("metrics0", "obs", "true_obstacles", "params", "pre", "mode", "dt"),
        ),
        "vehicle update": (
            functools.partial(usv_step, "kinematic"),
            ("usv", "speed_cmd", "heading_cmd", "scenario"),
        ),
    }


def _pair_part(config: Config, fn: Callable) -> Callable:
    """One pair: params, ``vo.PairGeometry``, candidate components (vx, vy) → ``fn``
    (a ``vo`` per-obstacle test)."""
    return functools.partial(fn, config)


def _metrics_part(metrics, obs, true_obstacles, params, pre, mode, dt):
    m = step_metrics(
        obs.usv_position[:2],
        true_obstacles,
        pre.r_disc,
        params.hull_radius,
        pre.tether_length,
        pre.distance_3d,
        pre.d_xy,
    )
    return metrics.update(m, pre.tether_length, pre.release, mode, dt)


def _whole_step(config: Config, capacity: int) -> Callable:
    """A simulator step on a batch of recorded states: observe at each state's own
    t and k, the simulator's planner (``rollout.batch_planner``), the metrics, the
    vehicle update (noise-free, kinematic)."""
    vehicle = jax.vmap(functools.partial(usv_step, "kinematic"))

    def step(params, memory, dt, scenario, usv, t, k, metrics):
        obs, true_obs = jax.vmap(observe)(scenario, usv, t, k)
        plan, memory = batch_planner(config, params, dt, capacity)(obs, memory)
        metrics = jax.vmap(_metrics_part)(
            metrics, obs, true_obs, params, plan.pre, plan.mode, dt
        )
        usv = vehicle(usv, plan.speed_cmd, plan.heading_cmd, scenario)
        return usv, memory, metrics

    return step


def _cycled(index: np.ndarray, size: int) -> np.ndarray:
    """``size`` entries of ``index`` repeated cyclically; [0] where it is empty."""
    index = index if index.size else np.zeros(1, np.int64)
    return index[np.arange(size) % index.size]


def _round_inputs(config, params, obs, memory, pre, capacity: int) -> dict:
    """The engine's evade work on the batch, and one full round of each part.

    The needing scenarios (v_nom forbidden) and their in-risk obstacle pairs, as the
    engine gathers them; the screen on every pair (to count the pairs with an
    undecided candidate) and the exact V_obs of every pair, OR-ed into each
    scenario's V_forb (= the engine's, for the selection round).
    """
    take = jax.tree.map
    need = np.asarray(~pre.nominal_safe)
    need_idx = np.flatnonzero(need)
    pairs = np.argwhere(need[:, None] & np.asarray(pre.in_risk))  # (P, 2) row-major
    row_of = np.cumsum(need) - 1  # scenario → its row among the needing ones
    scen = pairs[:, 0] if pairs.size else np.zeros(1, np.int64)
    slot = pairs[:, 1] if pairs.size else np.zeros(1, np.int64)
    n_idx = need_idx if need_idx.size else np.zeros(1, np.int64)
    win_fn = jax.jit(jax.vmap(_part_functions(config)[WINDOW][0]))
    windows = win_fn(*(take(lambda x: x[n_idx], a) for a in (params, pre, memory)))
    rows = np.maximum(row_of[scen], 0)
    geometry = pair_geometry(obs, pre, scen, slot)
    p_all = (
        take(lambda x: x[scen], params),
        geometry,
        windows[0][rows],
        windows[1][rows],
    )
    screen = jax.jit(jax.vmap(_pair_part(config, screened_forbidden)))(*p_all)
    exact = jax.jit(jax.vmap(_pair_part(config, obstacle_forbidden)))(*p_all)
    undecided = np.flatnonzero(np.asarray(jnp.any(screen[1], axis=1)))[: len(pairs)]
    forb = np.zeros(windows[0].shape, bool)
    worst = np.full(windows[0].shape, np.inf, windows[0].dtype)
    np.logical_or.at(forb, rows, np.asarray(exact[0]))
    np.minimum.at(worst, rows, np.asarray(exact[1]))
    r = _cycled(np.arange(need_idx.size), capacity)
    p = _cycled(np.arange(len(pairs)), capacity)
    slots = min(FALLBACK_SLOTS, need.size * pre.in_risk.shape[1])
    u = _cycled(undecided if screen_applies(config) else np.arange(len(pairs)), slots)
    pick = functools.partial(take, lambda x: x[n_idx[r]])
    out = dict(
        r_params=pick(params), r_obs=pick(obs), r_memory=pick(memory), r_pre=pick(pre),
        r_window=take(lambda x: x[r], windows), r_forb=jnp.asarray(forb[r]),
        r_worst=jnp.asarray(worst[r]) if config.emergency == "max-clearance" else None,
        n_need=int(need_idx.size), n_pairs=len(pairs), n_undecided=int(undecided.size),
        fallback_slots=slots,
    )  # fmt: skip
    for key, index in (("p", p), ("u", u)):
        for name, arg in zip(("params", "geometry", "vx", "vy"), p_all, strict=True):
            out[f"{key}_{name}"] = take(lambda x, i=index: x[i], arg)
    return out


def _step_inputs(config: Config, states: StateBatch, capacity: int) -> SimpleNamespace:
    """Every part's inputs on the batch (B, …), and one full round of each of the
    engine's evade parts (:func:`_round_inputs`)."""
    params, obs, memory, dt = states.params, states.obs, states.memory, states.dt
    pre = jax.jit(jax.vmap(functools.partial(prelude, config)))(params, obs, memory, dt)
    rounds = _round_inputs(config, params, obs, memory, pre, capacity)
    ev = jax.jit(
        lambda: _compacted_evasion(config, params, obs, memory, pre, capacity)
    )()
    _, heading_cmd, speed_cmd, mode, _ = jax.jit(jax.vmap(finish))(
        pre, ev[0], ev[1], memory
    )
    n_slots = obs.obstacles.length.shape[-1]
    metrics0 = jax.tree.map(
        lambda x: jnp.broadcast_to(x, dt.shape + x.shape),
        RunMetrics.empty(n_slots, dt.dtype),
    )
    usv = UsvState(
        obs.usv_position,
        obs.usv_velocity,
        states.usv_heading,
        jnp.sqrt(jnp.sum(obs.usv_velocity**2, -1)),  # surge (first-order model only)
        jax.tree.map(
            lambda x: jnp.broadcast_to(x, dt.shape + x.shape), Dof3State.zeros(dt.dtype)
        ),  # the 3-DOF state (unused: the profile's model is kinematic)
    )
    return SimpleNamespace(
        params=params, obs=obs, memory=memory, dt=dt, scenario=states.scenario,
        usv=usv, t=states.step.astype(dt.dtype) * dt, k=states.step, pre=pre,
        ev_velocity=ev[0], has_choice=ev[1],
        heading_cmd=heading_cmd, speed_cmd=speed_cmd, mode=mode, metrics0=metrics0,
        true_obstacles=obs.obstacles,  # noise-free encounters: seen = true
        **rounds,
    )  # fmt: skip


def _one(tree):
    return jax.tree.map(lambda x: x[0], tree)


def _whole_rounds(count: int, slots: int, batch: int) -> float:
    """Calls per scenario-step of a part run on whole rounds of ``slots``."""
    return -(-count // slots) * slots / batch


def call_weights(config: Config, info: dict, batch: int) -> dict[str, float]:
    """How often the engine runs each evade part per scenario-step on the batch:
    windows and selection on whole rounds of ``capacity`` needing scenarios; the
    screen on whole rounds of ``capacity`` pairs; the exact VO on whole rounds of
    ``fallback_slots`` undecided pairs (all pairs, in rounds of ``capacity``, where
    the screen does not apply)."""
    cap = info["capacity"]
    per_scenario = _whole_rounds(info["n_need"], cap, batch)
    if screen_applies(config):
        screen = _whole_rounds(info["n_pairs"], cap, batch)
        exact = _whole_rounds(info["n_undecided"], info["fallback_slots"], batch)
    else:
        screen, exact = 0.0, _whole_rounds(info["n_pairs"], cap, batch)
    return {WINDOW: per_scenario, SCREEN: screen, EXACT: exact, SELECTION: per_scenario}


def step_parts(config: Config, states: StateBatch, capacity: int):
    """Per-part functions of one simulator step and their batched inputs.

    Returns:
        (parts: name → (batched jitted fn, args), in step order; single: name →
        (fn, one-scenario or one-pair args) for the operation count; info dict with
        ``n_need`` (states needing the grid), ``rounds``, ``capacity``, ``n_pairs``
        (their in-risk pairs), ``n_undecided`` (pairs the screen leaves undecided),
        ``fallback_slots``, ``slots`` (name → calls per timed call) and
        ``obstacle_slots``).
    """
    x = _step_inputs(config, states, capacity)
    parts, single = {}, {}
    for name, (fn, inputs) in _part_functions(config).items():
        args = tuple(getattr(x, key) for key in inputs)
        parts[name] = (jax.jit(jax.vmap(fn)), args)
        single[name] = (fn, _one(args))
        if name == "prelude/v_nom VO":
            parts["evade (compacted)"] = (
                jax.jit(
                    lambda params, obs, memory, pre: _compacted_evasion(
                        config, params, obs, memory, pre, capacity
                    )
                ),
                (x.params, x.obs, x.memory, x.pre),
            )
    parts["whole step (one jit)"] = (
        jax.jit(_whole_step(config, capacity)),
        (x.params, x.memory, x.dt, x.scenario, x.usv, x.t, x.k, x.metrics0),
    )
    batch = x.dt.shape[0]
    slots = {name: batch for name in single}
    slots |= {WINDOW: capacity, SCREEN: capacity, SELECTION: capacity}
    slots[EXACT] = x.fallback_slots
    info = dict(
        n_need=x.n_need, rounds=-(-x.n_need // capacity), capacity=capacity,
        n_pairs=x.n_pairs, n_undecided=x.n_undecided,
        fallback_slots=x.fallback_slots, slots=slots,
        obstacle_slots=x.obs.obstacles.length.shape[-1],
    )  # fmt: skip
    return parts, single, info


# --------------------------------------------------------------------------------------
# The profile.


def _time_parts(parts, batch: int, log: Callable[[str], None]) -> list[dict]:
    """Median and best time of each part over interleaved rounds (so that every part
    sees the same background load)."""
    times: dict[str, list[tuple[float, float, float]]] = {name: [] for name in parts}
    for _ in range(PROFILE_ROUNDS):
        for name, (fn, args) in parts.items():
            times[name].append(time_function(fn, args))
    rows = []
    for name, t in times.items():
        median = statistics.median(x[0] for x in t)
        best = min(x[1] for x in t)
        rows.append(
            dict(
                part=name,
                us_per_step=median * 1e6,
                best_us_per_step=best * 1e6,
                ns_per_scenario=median * 1e9 / batch,
                cpu_per_wall=statistics.median(x[2] for x in t),
            )
        )
        log(f"{name:<{NAME_WIDTH}}{median * 1e6:>10.0f} µs (best {best * 1e6:.0f})")
    return rows


def _operation_table(single, rows, slots: dict[str, int], ghz: float) -> dict:
    """Per part: operation counts of one call (one scenario or one pair), XLA's
    flops, the one-core bound and the best measured time per call (ns); ``slots``:
    calls per timed call of each part."""
    timed = {r["part"]: r for r in rows}
    flops = {}
    for name, (fn, args) in single.items():
        counts = count_ops(jax.make_jaxpr(fn)(*args))
        counts["xla_flops"] = xla_flops(name, fn, *args)
        counts["bound_ns_1core"] = bound_s(counts, ghz) * 1e9
        counts["best_ns"] = timed[name]["best_us_per_step"] * 1e3 / slots[name]
        flops[name] = counts
    return flops


def _per_step_ops(flops: dict, weights: dict[str, float]) -> dict[str, float]:
    """Operations per scenario-step: the cheap parts once, each evade part
    ``weights[part]`` times (:func:`call_weights`)."""
    per_step = dict.fromkeys(FLOP_CATEGORIES, 0.0)
    once = dict.fromkeys(
        ("observe", "prelude", "finish", "metrics", "vehicle update"), 1.0
    )
    for name, times in (once | weights).items():
        for k in FLOP_CATEGORIES:
            per_step[k] += times * flops[name][k]
    return per_step


def run_profile(
    batch: int = PROFILE_BATCH,
    n_steps: int = DEFAULT_STEPS,
    capacity: int | None = None,
    dtype: Any = jnp.float32,
    seed: int = DEFAULT_SEED,
    log: Callable[[str], None] | None = None,
    numpy_scenarios: int = NUMPY_SCENARIOS,
) -> dict[str, Any]:
    """Time the parts of one simulator step at ``batch``; count their operations.

    The states are those of ``numpy_scenarios`` NumPy-baseline closed loops of
    ``n_steps`` steps, drawn with replacement where ``batch`` exceeds them. Call it
    inside ``jax.enable_x64(dtype == float64)``.
    """
    log = log or (lambda _: None)
    cap = capacity_for(batch, capacity)
    states, _, _ = recorded_states(numpy_scenarios, n_steps, dtype, seed)
    index = np.random.default_rng(seed).choice(
        states.size, batch, replace=batch > states.size
    )
    parts, single, info = step_parts(states.config, states.take(index), cap)
    overhead, _, _ = time_function(jax.jit(lambda x: x + 1), (jnp.zeros(4, dtype),))
    rows = _time_parts(parts, batch, log)
    ghz = cpu_ghz()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    flops = _operation_table(single, rows, info["slots"], ghz)
    # the engine runs each evade part on whole rounds (call_weights)
    weights = call_weights(states.config, info, batch)
    per_step = _per_step_ops(flops, weights)
    whole = next(r for r in rows if r["part"] == "whole step (one jit)")
    return {
        "batch": batch,
        "dtype": jnp.dtype(dtype).name,
        "capacity": cap,
        "grid_fraction": info["n_need"] / batch,
        "rounds": info["rounds"],
        "evade_evaluations_per_step": weights[WINDOW],
        "vo_screen": screen_applies(states.config),
        "obstacle_slots": info["obstacle_slots"],
        "pairs_per_step": info["n_pairs"] / batch,
        "undecided_pairs_per_step": info["n_undecided"] / batch,
        "pair_rounds": -(-info["n_pairs"] // cap),
        "fallback_slots": info["fallback_slots"],
        "fallback_rounds": -(-info["n_undecided"] // info["fallback_slots"]),
        "calls_per_step": weights,
        "dispatch_overhead_us": overhead * 1e6,
        "parts": rows,
        "flops_per_call": flops,
        "flops_per_step": per_step,
        "roofline": {
            "ghz": ghz,
            "cores": cores,
            "lanes_per_cycle": LANES_PER_CYCLE,
            "bound_steps_per_s": 1.0 / bound_s(per_step, ghz, cores),
            "measured_steps_per_s": batch / (whole["us_per_step"] * 1e-6),
            "best_steps_per_s": batch / (whole["best_us_per_step"] * 1e-6),
        },
        **machine_info(),
    }
