"""``ttavo bench --planner P``: the closed-loop rollout speed of any planner reference.

The rollout of :mod:`~ttavo_jax.studies.bench.throughput` (the benchmark encounters
of :func:`~ttavo_jax.studies.bench.inputs.encounter_batch`, paper configuration,
``rollout_batch(…, record=False)``) with ``config.planner = P``, timed the same way
(compile separately, median of ≥ 3 calls after a warm-up), as scenario-steps/s per
batch size. Unless P is ``tta-vo``, the built-in tta-vo is timed on the same batches
beside it, and the two runs' ``safe`` flags and metrics are compared (for
``ttavo_jax.studies.bench.numpy_planner:NUMPY_TTA_VO`` they should agree).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.planners.registry import for_config
from ttavo_jax.sim.rollout import verify, windowed
from ttavo_jax.studies.bench.inputs import DEFAULT_SEED, encounter_batch
from ttavo_jax.studies.bench.throughput import (
    DEFAULT_STEPS,
    _rollout_jit,
    _row,
    capacity_for,
    fmt_load,
    load_average,
    machine_info,
    machine_line,
    time_compiled,
)

BUILTIN = "tta-vo"
# A host planner runs one scenario-step at a time on the CPU: small default batches.
PLANNER_BATCHES = (1, 64)


def _inputs(planner: str, batch: int, dtype: Any, seed: int):
    """The benchmark batch run by ``planner``, its own parameters at their defaults."""
    config, params, scenario = encounter_batch(batch, dtype, seed)
    config = config.replace(planner=planner)
    own = {
        k: jnp.full((batch,), v, dtype)
        for k, v in for_config(config).defaults().items()
    }
    params = params.replace(planner=own)
    verify(config, params, scenario)  # a broken plug-in: one PlannerError line
    return windowed(config, params), params, scenario


def _time_rollout(planner, batch, n_steps, capacity, dtype, repeats, seed):
    """(row, host metrics dict) of one planner's rollout at one batch size."""
    config, params, scenario = _inputs(planner, batch, dtype, seed)
    cap = capacity_for(batch, capacity)
    timing, (_, metrics) = time_compiled(
        _rollout_jit,
        (config,),
        (params, scenario),
        dict(n_steps=n_steps, model="kinematic", record=False, capacity=cap),
        repeats,
    )
    name = jnp.dtype(dtype).name
    row = _row("rollout", batch, name, cap, timing, batch * n_steps, steps=n_steps)
    row["planner"] = planner
    host = jax.tree.map(np.asarray, run_metrics_dict(metrics))
    row["invalid_runs"] = int(np.sum(np.asarray(metrics.planner_error_step) >= 0))
    return row, host


def agreement(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, Any]:
    """How two runs of the same batch agree: equal ``safe`` flags of N, and the
    largest |difference| of d_bd_min and m_tet_min (m)."""

    def max_diff(name):
        x, y = a[name].astype(np.float64), b[name].astype(np.float64)
        return float(np.max(np.where(x == y, 0.0, np.abs(x - y))))  # inf == inf

    return {
        "safe_equal": int(np.sum(a["safe"] == b["safe"])),
        "runs": int(a["safe"].shape[0]),
        "max_abs_d_bd_min": max_diff("d_bd_min"),
        "max_abs_m_tet_min": max_diff("m_tet_min"),
    }


def run_planner_benchmark(
    planner: str,
    batches: Sequence[int] = PLANNER_BATCHES,
    n_steps: int = DEFAULT_STEPS,
    capacity: int | None = None,
    dtype: Any = jnp.float32,
    repeats: int = 3,
    seed: int = DEFAULT_SEED,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The ``ttavo bench --planner`` record (module docstring).

    Call it inside ``jax.enable_x64(dtype == float64)``.

    Raises:
        PlannerError: ``planner`` cannot be loaded or breaks the interface.
    """
    log = log or (lambda _: None)
    _inputs(planner, 1, dtype, seed)  # fail before anything is timed
    info = machine_info()
    log(f"machine: {info}")
    names = [planner] if planner == BUILTIN else [planner, BUILTIN]
    results = []
    for batch in batches:
        rows = {}
        for name in names:
            rows[name] = _time_rollout(
                name, batch, n_steps, capacity, dtype, repeats, seed
            )
            log(format_row(rows[name][0]))
        row, metrics = rows[planner]
        if planner != BUILTIN:
            ref, ref_metrics = rows[BUILTIN]
            row["vs_builtin"] = row["steps_per_s"] / ref["steps_per_s"]
            row["agreement"] = agreement(metrics, ref_metrics)
            results += [row, ref]
        else:
            results.append(row)
    return {
        "benchmark": "ttavo bench --planner",
        "planner": planner,
        "steps": n_steps,
        "seed": seed,
        **info,
        "load_average_end": load_average(),
        "dtype": jnp.dtype(dtype).name,
        "results": results,
    }


def format_row(r: dict[str, Any]) -> str:
    """One line of the ``--planner`` table."""
    ratio = r.get("vs_builtin")
    tail = f"{ratio:>10.3g}×" if ratio is not None else ""
    agree = r.get("agreement")
    if agree:
        tail += f"  safe {agree['safe_equal']}/{agree['runs']} equal"
    name = r["planner"].rpartition(":")[2] or r["planner"]
    return (
        f"{name:<14}{r['batch']:>6}  {r['dtype']:<8}{r['steps']:>6}"
        f"{r['compile_s']:>10.2f}{r['steps_per_s']:>12,.0f}"
        f"{r['best_steps_per_s']:>12,.0f}{r['cpu_per_wall']:>6.2f}"
        f"{r['invalid_runs']:>8}{tail}"
    )


def format_planner_report(record: dict[str, Any]) -> str:
    """Human-readable table of a :func:`run_planner_benchmark` record."""
    prov = record["provenance"]
    lines = [
        f"ttavo bench --planner {record['planner']} — closed-loop rollout, "
        f"scenario-steps/s (benchmark encounters, paper configuration, "
        f"K={record['steps']} steps)",
        f"device {prov['device']}, {record['cpu_count']} CPUs "
        f"(affinity {record['cpu_affinity']}), dtype {record['dtype']}",
        machine_line(record),
        f"load average (1, 5, 15 min) at start {fmt_load(record['load_average'])}, "
        f"at end {fmt_load(record['load_average_end'])}",
        "",
        f"{'planner':<14}{'batch':>6}  {'dtype':<8}{'steps':>6}{'compile s':>10}"
        f"{'steps/s':>12}{'best':>12}{'CPU':>6}{'invalid':>8}  vs tta-vo",
    ]
    lines += [format_row(r) for r in record["results"]]
    lines += [
        "",
        "steps/s: scenario-steps per second, median of the timed calls (best: the "
        "fastest); CPU: process CPU time / wall time; invalid: runs with a "
        "non-finite command; vs tta-vo: steps/s ratio to the built-in tta-vo on the "
        "same batch, and how many runs' safe flags equal its.",
    ]
    for r in record["results"]:
        if "agreement" in r:
            a = r["agreement"]
            lines.append(
                f"batch {r['batch']}: safe {a['safe_equal']}/{a['runs']} equal to "
                f"tta-vo's; max |Δ d_bd_min| {a['max_abs_d_bd_min']:.3g} m, "
                f"max |Δ m_tet_min| {a['max_abs_m_tet_min']:.3g} m"
            )
    return "\n".join(lines)
