"""Throughput benchmark (``ttavo bench``): closed-loop scenario-steps/s of the engine.

For the paper configuration (N_ψ × N_u = 150 × 13, three vessels, N_z = 10, N_θ = 360,
Δt = 0.1 s, default ``Config``/``Params``) it measures:

* ``planner-step`` — one batched planner step (vmapped ``planner.prelude``, the
  compacted ``planner.evade`` of the simulator, vmapped ``planner.finish``) on a batch
  of states recorded in closed-loop runs of the same encounters, so that the fraction
  needing the candidate grid is the one the simulator meets;
* ``rollout`` — ``rollout.rollout_batch(…, record=False)`` over K steps (metrics
  included) on the encounters of
  :func:`ttavo_jax.studies.bench.inputs.encounter_batch`;
* ``usv-step`` — the vehicle model alone (vmapped ``vehicles.usv_step`` over K steps of
  fixed commands on the same batch), so that the model's share of a closed-loop step
  is ``rollout`` time / ``usv-step`` time (``vehicle_cost``; ``--model``);
* the same closed loop as plain NumPy (:mod:`ttavo_jax.studies.bench.numpy_baseline`),
  the reference for the speed-ups and the source of the planner-step states.

Compile time (``lower`` + ``compile``) and steady-state throughput (median of ≥ 3 timed
calls after a warm-up call, ``block_until_ready``) are reported separately. Every record
carries :func:`ttavo_jax.runtime.provenance`. The per-part profile is
:mod:`ttavo_jax.studies.bench.profile`.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import (
    MODE_NOMINAL,
    Config,
    Observation,
    Params,
    PlannerMemory,
)
from ttavo_jax.core.vehicles import first_route_direction, usv_at_rest, usv_step
from ttavo_jax.planners.tta_vo.batch import batch_planner
from ttavo_jax.runtime import provenance
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.studies.bench.defaults import (
    DEFAULT_BATCHES,
    DEFAULT_CAPACITY,
    DEFAULT_SEED,
    DEFAULT_STEPS,
    NUMPY_SCENARIOS,
)
from ttavo_jax.studies.bench.inputs import (
    StateBatch,
    encounter_batch,
    recorded_states,
)

MODES_CHUNK = 128  # scenarios per run when counting the rollout modes


# --------------------------------------------------------------------------------------
# The benchmarked functions.


@functools.partial(jax.jit, static_argnames=("config", "capacity"))
def planner_step(
    config: Config,
    params: Params,
    obs: Observation,
    memory: PlannerMemory,
    dt: jax.Array,
    capacity: int,
):
    """One batched planner step as the simulator runs it (``rollout.batch_planner``:
    vmapped ``prelude``, the compacted ``evade`` with ``capacity`` slots per round,
    vmapped ``finish``); leading axis B everywhere.

    Returns:
        (v_cmd (B, 2), ψ_cmd (B,), mode (B,), next memory, window_overflow (B,)).
    """
    plan, next_memory = batch_planner(config, params, dt, capacity)(obs, memory)
    return (
        plan.velocity_cmd,
        plan.heading_cmd,
        plan.mode,
        next_memory,
        plan.window_overflow,
    )


_rollout_jit = jax.jit(
    rollout_batch, static_argnames=("config", "n_steps", "model", "record", "capacity")
)


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "capacity"))
def _rollout_modes(config, params, scenario, n_steps, capacity):
    """(B, K) modes of a rollout (XLA drops the rest of the recorded trajectory)."""
    traj, _ = rollout_batch(
        config, params, scenario, n_steps, record=True, capacity=capacity
    )
    return traj.mode


def rollout_modes(
    n: int,
    n_steps: int,
    dtype: Any,
    seed: int = DEFAULT_SEED,
    chunk: int = MODES_CHUNK,
) -> np.ndarray:
    """(n, K) modes of the first n ``encounter_batch`` scenarios (JAX rollout).

    Runs in chunks of min(n, ``chunk``) scenarios (one compilation).
    """
    chunk = min(n, chunk)
    total = -(-n // chunk) * chunk
    config, params, scenario = encounter_batch(total, dtype, seed)
    config = windowed(config, params)
    parts = []
    for start in range(0, total, chunk):
        sl = slice(start, start + chunk)
        part = jax.tree.map(lambda x: x[sl], (params, scenario))  # noqa: B023
        parts.append(
            np.asarray(
                _rollout_modes(config, *part, n_steps, min(chunk, DEFAULT_CAPACITY))
            )
        )
    return np.concatenate(parts)[:n]


# --------------------------------------------------------------------------------------
# Timing.


@dataclasses.dataclass(frozen=True)
class Timing:
    compile_s: float  # lower + compile
    median_s: float  # steady state, one call
    best_s: float
    repeats: int
    cpu_per_wall: float  # process CPU time / wall time over the timed calls


def time_compiled(
    jitted: Callable,
    static_prefix: tuple,
    args: tuple,
    static: dict[str, Any],
    repeats: int = 3,
    min_time_s: float = 1.0,
    max_repeats: int = 50,
) -> tuple[Timing, Any]:
    """Compile ``jitted(*static_prefix, *args, **static)`` ahead of time, then time it.

    One untimed warm-up call follows the compilation; then at least ``repeats``
    timed calls, more while their total is below ``min_time_s``.

    Returns:
        (the timing, the output of the warm-up call).
    """
    t0 = time.perf_counter()
    compiled = jitted.lower(*static_prefix, *args, **static).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))
    times: list[float] = []
    cpu0 = time.process_time()  # all threads of this process
    while len(times) < repeats or (
        sum(times) < min_time_s and len(times) < max_repeats
    ):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    cpu_per_wall = (time.process_time() - cpu0) / sum(times)
    timing = Timing(
        compile_s, statistics.median(times), min(times), len(times), cpu_per_wall
    )
    return timing, out


def time_function(
    fn: Callable, args: tuple, repeats: int = 5, min_time_s: float = 0.3
) -> tuple[float, float, float]:
    """(median, best) wall time (s) of ``fn(*args)`` (jitted; compiled by a first
    call), over ≥ ``repeats`` calls and ≥ ``min_time_s`` in total, and the process
    CPU time per wall time during them."""
    jax.block_until_ready(fn(*args))
    times: list[float] = []
    cpu0 = time.process_time()
    while len(times) < repeats or (sum(times) < min_time_s and len(times) < 200):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    cpu_per_wall = (time.process_time() - cpu0) / sum(times)
    return statistics.median(times), min(times), cpu_per_wall


def load_average() -> list[float] | None:
    """The 1, 5 and 15 min load averages, or None where the OS has none."""
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    """What the timings depend on beyond :func:`provenance`: CPUs and the load.

    Returns:
        ``provenance`` (versions, commit, XLA flags, device), ``cpu_count``,
        ``cpu_affinity``, ``processor`` and ``load_average`` at the time of the call.
    """
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    return {
        "provenance": provenance(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": None if affinity is None else len(affinity),
        "processor": platform.processor() or platform.machine(),
        "load_average": load_average(),
    }


def capacity_for(batch: int, capacity: int | None) -> int:
    """Compaction slots at ``batch``: ``capacity`` (default 64), at most the batch."""
    return max(1, min(batch, DEFAULT_CAPACITY if capacity is None else capacity))


# --------------------------------------------------------------------------------------
# The throughput table.


def _row(what, batch, dtype_name, cap, timing: Timing, steps_per_call, **extra):
    """One result row; ``steps_per_call`` scenario-steps per timed call."""
    row = dict(what=what, batch=batch, dtype=dtype_name, capacity=cap)
    if "steps" in extra:
        row["steps"] = extra.pop("steps")
    return row | dict(
        compile_s=timing.compile_s,
        steps_per_s=steps_per_call / timing.median_s,
        best_steps_per_s=steps_per_call / timing.best_s,
        cpu_per_wall=timing.cpu_per_wall,
        steps_per_cpu_s=steps_per_call / (timing.median_s * timing.cpu_per_wall),
        repeats=timing.repeats,
        **extra,
    )


def _planner_step_rows(
    states: StateBatch, modes, batches, capacity, repeats, seed, log
):
    """(a) one planner step on batches of recorded closed-loop states."""
    dtype_name = jnp.dtype(states.dt.dtype).name
    pick_rng = np.random.default_rng(seed)
    rows = []
    for batch in batches:
        cap = capacity_for(batch, capacity)
        index = pick_rng.choice(states.size, batch, replace=batch > states.size)
        sub = states.take(index)
        timing, out = time_compiled(
            planner_step,
            (sub.config,),
            (sub.params, sub.obs, sub.memory, sub.dt),
            dict(capacity=cap),
            repeats,
        )
        mode = np.asarray(out[2])
        same = np.array_equal(mode, modes.reshape(-1)[index])
        if dtype_name == "float64" and not same:
            log("warning: planner-step modes differ from the NumPy baseline")
        grid = float(np.mean(mode != MODE_NOMINAL))
        rows.append(
            _row(
                "planner-step",
                batch,
                dtype_name,
                cap,
                timing,
                batch,
                grid_fraction=grid,
            )
        )
        log(format_row(rows[-1]))
    return rows


@functools.partial(jax.jit, static_argnames=("model", "n_steps"))
def _vehicle_jit(scenario, model: str, n_steps: int):
    """K vmapped ``usv_step``s from rest, commands 1.2 m/s and 0.3 rad off the route."""

    def one(sc):
        d = first_route_direction(sc)
        heading = jnp.arctan2(d[1], d[0])
        usv = usv_at_rest(sc.usv_position, heading)
        speed = jnp.asarray(1.2, heading.dtype)

        def step(u, _):
            return usv_step(model, u, speed, heading + 0.3, sc), None

        return jax.lax.scan(step, usv, None, length=n_steps)[0].position

    return jax.vmap(one)(scenario)


def _vehicle_rows(batches, n_steps, dtype, model, repeats, seed, log):
    """(c) the vehicle model alone."""
    dtype_name = jnp.dtype(dtype).name
    rows = []
    for batch in batches:
        _, _, scenario = encounter_batch(batch, dtype, seed)
        timing, _ = time_compiled(
            _vehicle_jit, (), (scenario,), dict(model=model, n_steps=n_steps), repeats
        )
        row = _row("usv-step", batch, dtype_name, 0, timing, batch * n_steps)
        row.update(steps=n_steps, model=model, grid_fraction=0.0)
        rows.append(row)
        log(format_row(row))
    return rows


def vehicle_cost(results: Sequence[dict[str, Any]]) -> dict[int, float]:
    """batch → the vehicle step's time as a fraction of the closed-loop step's."""
    roll = {r["batch"]: r for r in results if r["what"] == "rollout"}
    return {
        r["batch"]: roll[r["batch"]]["steps_per_s"] / r["steps_per_s"]
        for r in results
        if r["what"] == "usv-step" and r["batch"] in roll
    }


def _rollout_rows(batches, n_steps, capacity, dtype, repeats, seed, log, model):
    """(b) the full rollout with metrics."""
    dtype_name = jnp.dtype(dtype).name
    all_modes = rollout_modes(max(batches), n_steps, dtype, seed)
    rows = []
    for batch in batches:
        cap = capacity_for(batch, capacity)
        config, params, scenario = encounter_batch(batch, dtype, seed)
        config = windowed(config, params)
        timing, (_, metrics) = time_compiled(
            _rollout_jit,
            (config,),
            (params, scenario),
            dict(n_steps=n_steps, model=model, record=False, capacity=cap),
            repeats,
        )
        row = _row(
            "rollout", batch, dtype_name, cap, timing, batch * n_steps,
            steps=n_steps,
            grid_fraction=float(np.mean(all_modes[:batch] != MODE_NOMINAL)),
            window_overflow_steps=int(np.sum(metrics.window_overflow_steps)),
            model=model,
        )  # fmt: skip
        rows.append(row)
        log(format_row(row))
    return rows


def _configuration(states: StateBatch, n_steps: int, seed: int) -> dict[str, Any]:
    config = states.config
    return {
        "heading_samples": config.heading_samples,
        "speed_samples": config.speed_samples,
        "vessels": int(states.obs.obstacles.length.shape[-1]),
        "depth_layers": config.depth_layers,
        "boundary_samples": config.boundary_samples,
        "dt": float(states.dt[0]),
        "window_headings": config.window_headings,
        "steps": n_steps,
        "seed": seed,
    }


def run_benchmark(
    batches: Sequence[int] = DEFAULT_BATCHES,
    n_steps: int = DEFAULT_STEPS,
    capacity: int | None = None,
    dtype: Any = jnp.float32,
    repeats: int = 3,
    seed: int = DEFAULT_SEED,
    numpy_scenarios: int = NUMPY_SCENARIOS,
    log: Callable[[str], None] | None = None,
    model: str | None = None,
) -> dict[str, Any]:
    """The benchmark record (``ttavo bench --json`` prints it).

    ``model``: None (the default table, kinematic rollout), or the USV model of the
    rollout rows, and then also ``usv-step`` rows and ``vehicle_cost`` (the planner-step
    rows and the NumPy reference do not depend on it).

    Call it inside ``jax.enable_x64(dtype == float64)``: float32 runs with x64 off (the
    kernels promote float32 inputs under x64).
    """
    log = log or (lambda _: None)
    info = machine_info()
    log(f"machine: {info}")
    # NumPy baseline; its closed loops give the planner-step states
    states, modes, reference = recorded_states(numpy_scenarios, n_steps, dtype, seed)
    log(
        f"numpy baseline: {reference['steps_per_s']:.0f} scenario-steps/s "
        f"(grid fraction {reference['grid_fraction']:.2f}); {states.size} states"
    )
    results = _planner_step_rows(states, modes, batches, capacity, repeats, seed, log)
    roll_model = model or "kinematic"
    results += _rollout_rows(
        batches, n_steps, capacity, dtype, repeats, seed, log, roll_model
    )
    if model is not None:
        results += _vehicle_rows(batches, n_steps, dtype, model, repeats, seed, log)
    for r in results:
        r["speedup_vs_numpy"] = r["steps_per_s"] / reference["steps_per_s"]
        r["cpu_speedup_vs_numpy"] = r["steps_per_cpu_s"] / reference["steps_per_cpu_s"]
    return {
        "benchmark": "ttavo bench",
        "configuration": _configuration(states, n_steps, seed),
        **info,
        "load_average_end": load_average(),
        "dtype": jnp.dtype(dtype).name,
        "model": roll_model,
        **({} if model is None else {"vehicle_cost": vehicle_cost(results)}),
        "results": results,
        "numpy_reference_steps_per_s": reference["steps_per_s"],
        "numpy_reference": reference,
    }


# --------------------------------------------------------------------------------------
# Text.


def fmt_load(load: Sequence[float] | None) -> str:
    """Load averages as text (``n/a`` where unknown)."""
    return "n/a" if load is None else ", ".join(f"{x:.2f}" for x in load)


def machine_line(record: dict[str, Any]) -> str:
    """The package and its versions, from the record's provenance."""
    prov = record["provenance"]
    commit = prov["git_commit"] or "no git checkout"
    return (
        f"ttavo_jax {prov['ttavo_jax']} ({commit}), Python {prov['python']}, "
        f"determinism {prov['determinism']}"
    )


def format_row(r: dict[str, Any]) -> str:
    """One line of the throughput table."""
    speedup = r.get("speedup_vs_numpy")
    tail = f"  {speedup:7.1f}×" if speedup is not None else ""
    return (
        f"{r['what']:<13}{r['batch']:>6}  {r['dtype']:<8}{r['capacity']:>5}"
        f"{r['compile_s']:>10.2f}{r['steps_per_s']:>12,.0f}{r['best_steps_per_s']:>12,.0f}"
        f"{r['cpu_per_wall']:>6.2f}{r['steps_per_cpu_s']:>12,.0f}"
        f"{r['grid_fraction']:>6.2f}{tail}"
    )


def format_report(record: dict[str, Any]) -> str:
    """Human-readable table of a :func:`run_benchmark` record."""
    cfg = record["configuration"]
    prov = record["provenance"]
    lines = [
        "ttavo bench — closed-loop scenario-steps/s (paper configuration: "
        f"{cfg['heading_samples']}×{cfg['speed_samples']} grid, {cfg['vessels']} "
        f"vessels, N_z={cfg['depth_layers']}, N_θ={cfg['boundary_samples']}, "
        f"Δt={cfg['dt']:.3g} s, window {cfg['window_headings']} headings, "
        f"K={cfg['steps']} steps)",
        f"device {prov['device']}, {record['cpu_count']} CPUs "
        f"(affinity {record['cpu_affinity']}), JAX {prov['jax']}, "
        f"NumPy {prov['numpy']}, dtype {record['dtype']}, "
        f"XLA_FLAGS={prov['xla_flags'] or '(none)'!r}",
        machine_line(record),
        f"load average (1, 5, 15 min) at start {fmt_load(record['load_average'])}, "
        f"at end {fmt_load(record['load_average_end'])}",
        "",
        f"{'what':<13}{'batch':>6}  {'dtype':<8}{'cap':>5}{'compile s':>10}"
        f"{'steps/s':>12}{'best':>12}{'CPU':>6}{'steps/CPU-s':>12}{'grid':>6}"
        "  vs NumPy",
    ]
    lines += [format_row(r) for r in record["results"]]
    cost = record.get("vehicle_cost", {})
    if cost:
        parts = ", ".join(f"batch {b}: {100 * c:.1f} %" for b, c in cost.items())
        lines.append(
            f"USV model {record.get('model', 'kinematic')}: one vehicle step costs "
            f"{parts} of a closed-loop step (rollout time / usv-step time)"
        )
    ref = record["numpy_reference"]
    lines += [
        "",
        f"NumPy reference (one scenario at a time, {ref['dtype']}, "
        f"{ref['scenarios']} scenarios × {ref['steps']} steps, grid fraction "
        f"{ref['grid_fraction']:.2f}): {ref['steps_per_s']:,.0f} scenario-steps/s, "
        f"{ref['steps_per_cpu_s']:,.0f} per CPU-second",
        "steps/s: scenario-steps per second, median of the timed calls (best: the "
        "fastest call); CPU: process CPU time / wall time during the timed calls "
        "(< 1: other processes took the cores; ≤ 2 on 2 cores); steps/CPU-s: per "
        "second of CPU time, what one busy core gets; grid: fraction of the "
        "scenario-steps whose v_nom was forbidden (candidate grid evaluated); cap: "
        "compaction slots; vs NumPy: steps/s ratio to the NumPy reference.",
    ]
    return "\n".join(lines)
