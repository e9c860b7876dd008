"""Monte-Carlo safety sweeps: random encounters × parameter points (``ttavo sweep``).

Execution: the points are grouped by their static combination (``Config``, model);
each group compiles ONE function — ``jax.vmap`` of the rollout over (scenario,
parameter point) pairs — and runs it over fixed-size padded chunks of pairs, so the
chunk count never causes a recompilation. Every chunk's per-run metrics are written
atomically to ``DIR/chunks/`` (:mod:`~ttavo_jax.studies.sweep.chunks`) as soon as its
wave is done: a run stopped at any moment (Ctrl-C raises KeyboardInterrupt through here
unchanged, a kill) keeps every finished chunk, and ``resume=True`` continues to
byte-identical results. The stored hash of the resolved sweep, which includes the
package version, refuses to resume a different sweep.

Scale-out (:mod:`ttavo_jax.sim.sharding`): the chunks run in waves, one per local
device, each device running the same compiled program, so the results are
byte-identical on 1 or N devices; with ``jax.distributed`` each process computes
its share of the chunks into the same, shared DIR and process 0 merges them after a
barrier. Neither count enters the hash.

Outputs in DIR (docs/files.md; written by :mod:`ttavo_jax.studies.sweep.outputs`):
``sweep.json``, ``results.csv`` (one row per point × scenario,
:mod:`ttavo_jax.studies.sweep.table`), ``results.npz``, ``summary.json`` (per point:
safe rate and CI, failure counts, medians), ``report.md`` with PNG figures
(:mod:`~ttavo_jax.studies.sweep.report`) and ``timing.json`` (one record per session);
each records :func:`ttavo_jax.runtime.provenance`.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.scenario_text import dumps_scenario
from ttavo_jax.config.sweep import Sweep, check_memory
from ttavo_jax.core.types import Params
from ttavo_jax.runtime import provenance
from ttavo_jax.sim import encounters, export, sharding
from ttavo_jax.studies.sweep import chunks as store
from ttavo_jax.studies.sweep import report
from ttavo_jax.studies.sweep.outputs import write_results
from ttavo_jax.studies.sweep.result import SweepResult
from ttavo_jax.studies.sweep.runner import ChunkRunner


def x64(sweep: Sweep):
    """The precision scope of a sweep's computations (``jax.enable_x64``)."""
    return jax.enable_x64(sweep.dtype == "float64")


def generate_scenarios(sweep: Sweep, indices: Any = None):
    """Host pytrees (Scenario, EncounterInfo) of the sweep's scenarios ``indices``
    (default all), in the sweep's dtype; with ``exclude_unavoidable`` the encounters
    proven unavoidable are redrawn (:func:`sweep_avoid.generate_avoidable`)."""
    if indices is None:
        indices = np.arange(sweep.scenarios)
    if sweep.situations:  # fixed encounters instead of the generator's
        from ttavo_jax.studies.sweep.sets import situation_batch

        with x64(sweep):
            return situation_batch(sweep, indices)
    if sweep.exclude_unavoidable:
        from ttavo_jax.studies.sweep.avoid import generate_avoidable

        with x64(sweep):
            return generate_avoidable(sweep, indices)[:2]
    with x64(sweep):
        return encounters.generate_batch(
            sweep.generator, sweep.seed, indices, sweep.duration, sweep.dt, sweep.dtype
        )


def _uniform_params(sweep, dtype) -> list[Params]:
    """Every point's Params, with one set of plug-in keys (``Params.planner``) so that
    they stack: a key a point's planner does not declare is 0 there (never read)."""
    points = [p.params(dtype) for p in sweep.points]
    keys = sorted({k for p in points for k in p.planner})
    zero = jax.numpy.zeros((), dtype)
    return [
        p.replace(planner={k: p.planner.get(k, zero) for k in keys}) for p in points
    ]


def _stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


# --------------------------------------------------------------------------------------
# The workflow.


def _mesh_devices(devices: int | None) -> list[Any]:
    try:
        return list(sharding.device_mesh(devices).devices.flat)
    except ValueError as err:
        local = jax.local_devices()
        raise ConfigError(
            "command line",
            "--devices",
            f"{err} ({len(local)} local {local[0].platform} device(s))",
        ) from None


def _describe(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _session(sweep: Sweep, devices: list[Any], prov: Mapping, done: int) -> dict:
    """This session's timing.json record, before its chunks run."""
    return {
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "device": str(devices[0]),
        "devices": [str(d) for d in devices],
        "process_id": jax.process_index(),
        "num_processes": jax.process_count(),
        "cpu_count": os.cpu_count(),
        "load_average": _load_average(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "dtype": sweep.dtype,
        "chunk_size": sweep.chunk_size,
        "capacity": sweep.capacity,
        "n_steps": sweep.n_steps,
        "runs_stored": done,
        "provenance": dict(prov),
        "groups": [],
    }


def _progress_bar(sweep: Sweep, total: int, done: int):
    from tqdm import tqdm

    pid, n_proc = jax.process_index(), jax.process_count()
    return tqdm(
        total=total,
        initial=done,
        unit="scen",
        desc=sweep.name + (f" [process {pid}/{n_proc}]" if n_proc > 1 else ""),
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0.1,
    )


def run_sweep(
    sweep: Sweep,
    out: str | os.PathLike,
    resume: bool = False,
    progress: bool = True,
    write_outputs: bool = True,
    devices: int | None = None,
) -> SweepResult | None:
    """Run (or resume) a sweep into folder ``out``.

    Every check (memory estimate against the machine's, ``devices``, an existing
    DIR) happens before DIR is created. In a multi-process run (``jax.distributed``
    initialized) each process computes its share of the chunks
    (:func:`sharding.my_chunks`) into ``out/chunks/`` (``out`` must be on a
    filesystem shared by all processes); after a barrier process 0 merges every
    chunk and writes the outputs, the others return None.

    Args:
        sweep: the validated sweep.
        out: output folder.
        resume: continue a sweep already in ``out`` (its hash must match).
        progress: show a tqdm progress bar on stderr.
        write_outputs: write the results, summary, report and timing at the end
            (:func:`write_results`).
        devices: local devices to use (default: all).

    Raises:
        ConfigError: too large for this machine, bad ``devices``, or DIR holds
            another sweep.
        KeyboardInterrupt: passed on unchanged; the finished chunks stay in DIR.
    """
    out = Path(out)
    check_memory(sweep)
    mesh_devices = _mesh_devices(devices)
    prov = provenance()
    if jax.process_count() == 1:
        store.prepare_output(sweep, out, resume, prov)
    else:
        store.prepare_processes(sweep, out, resume, prov)
    with x64(sweep):
        result = _execute(sweep, out, resume, progress, mesh_devices, prov)
    if result is not None and write_outputs:
        if sweep.avoidability:
            _write_with_avoidability(result, out, progress)
        else:
            write_results(result, out)
    return result


def _write_with_avoidability(result: SweepResult, out: Path, progress: bool) -> None:
    """Classify the encounters (docs/avoidability.md) and write every output with the
    avoidability columns, report section, figure and summary."""
    from ttavo_jax.studies.sweep import avoid as sweep_avoid
    from ttavo_jax.studies.sweep.table import report_inputs

    columns, record = sweep_avoid.sweep_avoidability(result, out, progress)
    result.timing["avoidability_s"] = round(record["seconds"], 3)
    inputs = report_inputs(result, columns)
    write_results(
        result,
        out,
        columns,
        sweep_avoid.sections(record),
        [*report.FIGURES, sweep_avoid.failure_figures(result)],
        {"avoidability": sweep_avoid.avoidability_summary(inputs, record)},
    )


def _avoid_compilations(sweep: Sweep, scen: Any) -> list:
    """The classification's compilations (``avoid.precompile.compile_jobs``), to run on
    the compile thread while the last chunks run; none without avoidability."""
    if not sweep.avoidability:
        return []
    from ttavo_jax.studies.sweep.avoid import compile_jobs

    return compile_jobs(sweep, scen)


def _execute(sweep, out: Path, resume: bool, progress: bool, devices, prov):
    """Generate, run this process's missing chunks, merge; None off process 0."""
    pid, n_proc = jax.process_index(), jax.process_count()
    bar = None
    t_start = time.perf_counter()
    try:
        scen, info = generate_scenarios(sweep)
        plan = store.plan(sweep)
        # This process's share of the fixed plan: the same whatever is stored already,
        # so processes that look at DIR at different moments agree on it.
        mine = [plan[i] for i in sharding.my_chunks(len(plan))]
        results: dict[tuple[int, int], dict] = {}
        for chunk in mine if resume else ():
            data = store.read_chunk(out, chunk)
            if data is not None:
                results[chunk[:2]] = data
        done = sum(len(data["point"]) for data in results.values())
        if progress:
            bar = _progress_bar(sweep, sum(len(ch[2]) for ch in mine), done)
        timing = _session(sweep, devices, prov, done)
        dtype = jax.numpy.dtype(sweep.dtype)
        params_all = _stack(_uniform_params(sweep, dtype))
        todo = [ch for ch in mine if ch[:2] not in results]
        after = _avoid_compilations(sweep, scen) if pid == 0 else []
        runner = ChunkRunner(sweep, out, todo, (params_all, scen), results, bar, after)
        timing["groups"] = runner.run(devices)
        if after:
            timing["after_compile_wait_s"] = round(runner.after_wait_s, 3)
        timing["compute_s"] = round(time.perf_counter() - t_start, 3)
        if n_proc > 1 and pid != 0:
            store.write_process_timing(out, timing)
    except BaseException as err:
        sharding.fail("done", _describe(err))  # the other processes stop waiting
        raise
    finally:
        if bar is not None:
            bar.close()
    sharding.barrier("done")  # every process has written its share
    if pid != 0:
        return None
    if n_proc > 1:
        timing["processes"] = store.merge_processes(out, plan, results, n_proc)
    metrics = store.assemble(sweep, plan, results)
    overflow = int(np.sum(metrics.get("window_overflow_steps", 0)))
    if overflow:
        print(
            f"warning: {overflow} planner step(s) had a heading window too small "
            "for their parameters (results there are not exact)",
            file=sys.stderr,
        )
    timing["total_s"] = round(time.perf_counter() - t_start, 3)
    return SweepResult(sweep, metrics, scen, info, timing)


# --------------------------------------------------------------------------------------
# Export of one generated scenario to a scenario file.


def export_scenario(sweep: Sweep, index: int, point: int = 0) -> str:
    """Scenario-file text of scenario ``index`` with the settings of point ``point``.

    ``ttavo simulate`` of it reproduces that run's metrics exactly (same dtype).

    Raises:
        ConfigError: ``index`` or ``point`` out of range (``--export``/``--point``).
    """
    if not 0 <= index < sweep.scenarios:
        raise ConfigError(
            "command line",
            "--export",
            f"scenario index must be in 0..{sweep.scenarios - 1}, got {index}",
        )
    if not 0 <= point < len(sweep.points):
        raise ConfigError(
            "command line",
            "--point",
            f"point index must be in 0..{len(sweep.points) - 1}, got {point}",
        )
    scen, info = generate_scenarios(sweep, [index])
    p = sweep.points[point]
    spec = export.scenario_spec(
        export.take(scen, 0),
        export.take(info, 0),
        sweep.duration,
        planner=p.setting["planner"],
        model=p.model,
        params=p.file_params(),
        planner_params=dict(p.planner_params),
    )
    types = encounters.type_names(np.asarray(info.vessel_type)[0])
    head = (
        f"# Exported from sweep {sweep.name!r} ({sweep.source}, hash "
        f"{sweep.config_hash}):\n# scenario {index} (seed {sweep.seed}), point "
        f"{point} ({p.label}); vessels: {', '.join(t for t in types if t)}.\n"
    )
    return head + dumps_scenario(spec)
