"""Per-part profile of one simulator step, its operation count and a roofline
(``ttavo bench --profile``).

Each part of a step (observe, prelude and its pieces, the compacted evade and one
round of it, finish, metrics, the vehicle update, and the whole step in one jit) is
jitted and vmapped on its own and timed on a batch of recorded closed-loop states
(:func:`ttavo_jax.studies.bench_inputs.recorded_states`). The elementwise operations of
each part are counted on its jaxpr (:mod:`ttavo_jax.studies.roofline`, cross-checked
with XLA's cost analysis) and turned into a compute bound per scenario-step.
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
from ttavo_jax.core.planner import (
    evade,
    finish,
    planner_radius,
    prelude,
    window_candidates,
)
from ttavo_jax.core.types import Config
from ttavo_jax.core.vehicles import UsvState, usv_step
from ttavo_jax.core.vo import (
    forbidden,
    obstacle_frames,
    risk_set,
    velocity_clearance,
)
from ttavo_jax.sim.batch_planner import _compacted_evasion, batch_planner
from ttavo_jax.studies.bench import (
    DEFAULT_STEPS,
    NUMPY_SCENARIOS,
    capacity_for,
    fmt_load,
    machine_info,
    machine_line,
    time_function,
)
from ttavo_jax.studies.bench_inputs import DEFAULT_SEED, StateBatch, recorded_states
from ttavo_jax.studies.roofline import (
    FLOP_CATEGORIES,
    LANES_PER_CYCLE,
    bound_s,
    count_ops,
    cpu_ghz,
    xla_flops,
)

PROFILE_BATCH = 1024
PROFILE_ROUNDS = 3  # interleaved timing rounds of the profile

# --------------------------------------------------------------------------------------
# The parts of one step.


def _part_functions(config: Config) -> dict[str, tuple[Callable, tuple[str, ...]]]:
    """Per-scenario function of each part and the names of its inputs
    (:func:`_step_inputs`); ``r_*``: one compaction round's inputs."""

    def nominal_vo(params, obs, pre):
        ob, usv_xy = obs.obstacles, obs.usv_position[:2]
        in_risk = risk_set(config, params, ob, usv_xy, pre.sd0, pre.r_disc)
        clear = velocity_clearance(
            config, params, ob, pre.r0, pre.a, pre.b, pre.sd0, pre.r_disc, pre.v_nom
        )
        return forbidden(config, clear, in_risk)

    def candidate_vo(params, obs, pre, velocities):
        clear = velocity_clearance(
            config, params, obs.obstacles, pre.r0, pre.a, pre.b, pre.sd0, pre.r_disc,
            velocities,
        )  # fmt: skip
        return forbidden(config, clear, pre.in_risk)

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
        "evade/one round": (
            functools.partial(evade, config),
            ("r_params", "r_obs", "r_memory", "r_pre"),
        ),
        "evade/one round: candidate VO": (
            candidate_vo,
            ("r_params", "r_obs", "r_pre", "r_velocities"),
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


def _window_velocities(config: Config):
    """(n_c, n_u, 2) candidate velocities of the heading window ``evade`` evaluates."""

    def velocities(params, memory, pre):
        return window_candidates(config, params, pre.heading_nom, memory.heading_cmd)[0]

    return velocities


def _step_inputs(config: Config, states: StateBatch, capacity: int) -> SimpleNamespace:
    """Every part's inputs on the batch (B, …), and one full compaction round of
    ``capacity`` states whose v_nom is forbidden (``r_*``)."""
    params, obs, memory, dt = states.params, states.obs, states.memory, states.dt
    pre = jax.jit(jax.vmap(functools.partial(prelude, config)))(params, obs, memory, dt)
    need_idx = np.flatnonzero(np.asarray(~pre.nominal_safe))
    n_need = int(need_idx.size)
    if need_idx.size == 0:
        need_idx = np.zeros(1, np.int64)
    round_idx = need_idx[np.arange(capacity) % need_idx.size]
    pick = functools.partial(jax.tree.map, lambda x: x[round_idx])
    r_params, r_obs, r_memory, r_pre = pick(params), pick(obs), pick(memory), pick(pre)
    r_velocities = jax.jit(jax.vmap(_window_velocities(config)))(
        r_params, r_memory, r_pre
    )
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
    )
    return SimpleNamespace(
        params=params, obs=obs, memory=memory, dt=dt, scenario=states.scenario,
        usv=usv, t=states.step.astype(dt.dtype) * dt, k=states.step, pre=pre,
        r_params=r_params, r_obs=r_obs, r_memory=r_memory, r_pre=r_pre,
        r_velocities=r_velocities, ev_velocity=ev[0], has_choice=ev[1],
        heading_cmd=heading_cmd, speed_cmd=speed_cmd, mode=mode, metrics0=metrics0,
        true_obstacles=obs.obstacles,  # noise-free encounters: seen = true
        n_need=n_need,
    )  # fmt: skip


def _one(tree):
    return jax.tree.map(lambda x: x[0], tree)


def step_parts(config: Config, states: StateBatch, capacity: int):
    """Per-part functions of one simulator step and their batched inputs.

    Returns:
        (parts: name → (batched jitted fn, args), in step order; single: name →
        (fn, one-scenario args) for the operation count; info dict with ``n_need``
        (states needing the grid), ``rounds`` and ``capacity``).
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
    rounds = -(-x.n_need // capacity)
    return parts, single, dict(n_need=x.n_need, rounds=rounds, capacity=capacity)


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
        log(f"{name:<34}{median * 1e6:>10.0f} µs (best {best * 1e6:.0f})")
    return rows


def _operation_table(single, rows, batch: int, capacity: int, ghz: float) -> dict:
    """Per part: operation counts of one call, XLA's flops, the one-core bound and
    the best measured time per call (ns)."""
    timed = {r["part"]: r for r in rows}
    flops = {}
    for name, (fn, args) in single.items():
        counts = count_ops(jax.make_jaxpr(fn)(*args))
        counts["xla_flops"] = xla_flops(name, fn, *args)
        per_call = capacity if name.startswith("evade/") else batch
        counts["bound_ns_1core"] = bound_s(counts, ghz) * 1e9
        counts["best_ns"] = timed[name]["best_us_per_step"] * 1e3 / per_call
        flops[name] = counts
    return flops


def _per_step_ops(flops: dict, evaluations: float) -> dict[str, float]:
    """Operations per scenario-step: the cheap parts once, ``evaluations`` evades."""
    per_step = dict.fromkeys(FLOP_CATEGORIES, 0.0)
    for name in ("observe", "prelude", "finish", "metrics", "vehicle update"):
        for k in FLOP_CATEGORIES:
            per_step[k] += flops[name][k]
    for k in FLOP_CATEGORIES:
        per_step[k] += evaluations * flops["evade/one round"][k]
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
    flops = _operation_table(single, rows, batch, cap, ghz)
    # evade runs on whole compaction rounds: rounds × capacity evaluations per step
    evaluations = info["rounds"] * cap / batch
    per_step = _per_step_ops(flops, evaluations)
    whole = next(r for r in rows if r["part"] == "whole step (one jit)")
    return {
        "batch": batch,
        "dtype": jnp.dtype(dtype).name,
        "capacity": cap,
        "grid_fraction": info["n_need"] / batch,
        "rounds": info["rounds"],
        "evade_evaluations_per_step": evaluations,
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


def _operation_lines(record: dict[str, Any]) -> list[str]:
    lines = [
        f"{'part':<31}"
        + "".join(f"{k[:7]:>9}" for k in FLOP_CATEGORIES)
        + f"{'XLA':>9}{'bound ns':>10}{'best ns':>9}",
    ]
    for name, c in record["flops_per_call"].items():
        xla = c.get("xla_flops")
        lines.append(
            f"{name:<31}"
            + "".join(f"{c[k]:>9.0f}" for k in FLOP_CATEGORIES)
            + (f"{xla:>9.0f}" if xla is not None else f"{'n/a':>9}")
            + f"{c['bound_ns_1core']:>10.0f}{c['best_ns']:>9.0f}"
        )
    ps = record["flops_per_step"]
    lines.append(
        f"{'per scenario-step':<31}"
        + "".join(f"{ps[k]:>9.0f}" for k in FLOP_CATEGORIES)
        + f"  (evade × {record['evade_evaluations_per_step']:.2f})"
    )
    return lines


def format_profile(record: dict[str, Any]) -> str:
    """Human-readable profile and roofline of a :func:`run_profile` record."""
    prov = record["provenance"]
    lines = [
        f"ttavo bench --profile — one simulator step at batch {record['batch']} "
        f"({record['dtype']}, capacity {record['capacity']}, grid fraction "
        f"{record['grid_fraction']:.2f}: {record['rounds']} compaction rounds)",
        f"device {prov['device']}, {record['cpu_count']} CPUs, JAX "
        f"{prov['jax']}, XLA_FLAGS={prov['xla_flags'] or '(none)'!r}, load "
        f"average {fmt_load(record['load_average'])}; a trivial jitted call costs "
        f"{record['dispatch_overhead_us']:.0f} µs",
        machine_line(record),
        "",
        f"{'part':<34}{'µs/step':>10}{'best µs':>10}{'ns/scenario':>13}{'CPU':>6}",
    ]
    for r in record["parts"]:
        lines.append(
            f"{r['part']:<34}{r['us_per_step']:>10.0f}{r['best_us_per_step']:>10.0f}"
            f"{r['ns_per_scenario']:>13.0f}{r['cpu_per_wall']:>6.2f}"
        )
    roof = record["roofline"]
    lines += [
        "(each part jitted and vmapped on its own; median of the medians and best of "
        f"{PROFILE_ROUNDS} interleaved rounds of ≥ 5 calls; "
        "'evade/one round' is one vmapped evade over `capacity` scenarios — the "
        "compacted evade runs `rounds` of them and gathers/scatters around them)",
        "",
        "operations per call, one scenario (jaxpr count, loops multiplied out; XLA's "
        "cost analysis counts loop bodies once); compute bound on one core vs the "
        "best measured time per scenario:",
        *_operation_lines(record),
        "",
        f"roofline: {roof['cores']} cores × {roof['ghz']:.2f} GHz; results/cycle/core "
        + ", ".join(f"{k} {v:.2f}" for k, v in roof["lanes_per_cycle"].items()),
        f"  compute bound {roof['bound_steps_per_s']:,.0f} scenario-steps/s; "
        f"measured whole step {roof['measured_steps_per_s']:,.0f} (median), "
        f"{roof['best_steps_per_s']:,.0f} (best) = "
        f"{100 * roof['best_steps_per_s'] / roof['bound_steps_per_s']:.0f}% of the "
        "bound",
    ]
    return "\n".join(lines)
