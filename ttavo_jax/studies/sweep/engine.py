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

import collections
import concurrent.futures
import dataclasses
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.scenario_text import dumps_scenario
from ttavo_jax.config.sweep import Sweep, check_memory
from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.core.types import Config, Params
from ttavo_jax.runtime import provenance
from ttavo_jax.sim import encounters, export, sharding
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.studies.sweep import chunks as store
from ttavo_jax.studies.sweep import report
from ttavo_jax.studies.sweep.outputs import write_results
from ttavo_jax.studies.sweep.result import SweepResult

# Traces of the chunk function per static combination, and its compilations per
# (static combination, device): one trace per combination and one executable per
# device that runs its chunks, whatever the chunk count (tests count both).
TRACE_COUNTS: collections.Counter = collections.Counter()
COMPILE_COUNTS: collections.Counter = collections.Counter()
# Compile the next static group on a thread while the current chunk runs (XLA's
# compiler is single-threaded; the run leaves part of the second core idle).
COMPILE_AHEAD = os.environ.get("TTAVO_COMPILE_AHEAD", "1") != "0"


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


def chunk_function(config: Config, model: str, n_steps: int, capacity: int):
    """A fresh jitted function: (params batch, scenario batch) → per-run metrics.

    Row b of both batches is one (scenario, point) run (``rollout_batch``); every
    call with the same batch size reuses one compilation. ``config`` must already
    carry its heading window (``rollout.windowed``) so that nothing is sized from
    traced values. ``TRACE_COUNTS[(config, model)]`` counts the traces.
    """

    def run(params: Params, scenarios):
        TRACE_COUNTS[(config, model)] += 1
        _, m = rollout_batch(config, params, scenarios, n_steps, model, False, capacity)
        out = run_metrics_dict(m)
        out["window_overflow_steps"] = m.window_overflow_steps
        return out

    return jax.jit(run)


def _uniform_params(sweep, dtype) -> list[Params]:
    """Every point's Params, with one set of plug-in keys (``Params.planner``) so that
    they stack: a key a point's planner does not declare is 0 there (never read)."""
    points = [p.params(dtype) for p in sweep.points]
    keys = sorted({k for p in points for k in p.planner})
    zero = jax.numpy.zeros((), dtype)
    return [
        p.replace(planner={k: p.planner.get(k, zero) for k in keys}) for p in points
    ]


def _take(tree: Any, index: np.ndarray) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


# --------------------------------------------------------------------------------------
# Running the chunks.


class _ChunkRunner:
    """Runs chunks ``todo`` (plan order) in waves over ``devices``
    (:func:`sharding.run_waves`) and keeps the per-group timing.

    A wave takes the next chunk for each device, whatever their groups (a sweep of
    many one-chunk groups still fills every device). Each chunk file is written
    atomically as soon as its wave is done and its metrics stored in ``results``.
    A group's function is traced once and compiled once per device that gets one of
    its chunks, before the wave that first needs it is dispatched: by the main
    thread, or ahead on the compile thread while the previous wave runs
    (:data:`COMPILE_AHEAD`: ``compile_ahead_s`` of its ``compile_s``, of which the
    main thread still waited ``compile_wait_s``). A group's
    ``run_s`` is the wall time of the waves that ran its chunks, shared equally by a
    wave's chunks (compilations excluded).
    """

    def __init__(self, sweep, out, todo, host, results, bar, after=()):
        self.sweep, self.out, self.todo, self.results, self.bar = (
            sweep, out, todo, results, bar,
        )  # fmt: skip
        self.params_all, self.scen = host
        self.groups = sweep.groups()
        self.fns: dict[int, Any] = {}  # group → (windowed config, jitted fn, traces)
        self.compiled: dict[tuple[int, Any], Any] = {}
        self.stats: dict[int, dict[str, Any]] = {}
        # Compilation ahead (COMPILE_AHEAD): one thread compiles the next group
        # while the current chunk runs; its futures by (group, device).
        self.ahead: dict[tuple[int, Any], concurrent.futures.Future] = {}
        self.pool: concurrent.futures.ThreadPoolExecutor | None = None
        self.devices: list[Any] = []
        self.lock = threading.Lock()
        self.after = list(after)  # compilations for after the runs (ahead too)
        self.after_wait_s = 0.0  # waited for them once the runs were done

    def inputs(self, i: int) -> tuple:
        _, _, p, s = self.todo[i]
        pad = self.sweep.chunk_size - len(p)
        p_pad = np.concatenate([p, np.repeat(p[-1:], pad)])
        s_pad = np.concatenate([s, np.repeat(s[-1:], pad)])
        return _take(self.params_all, p_pad), _take(self.scen, s_pad)

    def _function(self, g: int):
        if g not in self.fns:
            (config, model), members = self.groups[g]
            # One heading window for the whole group (the widest any point needs),
            # so the group compiles once whatever its traced values.
            config = windowed(config, _take(self.params_all, np.asarray(members)))
            sw = self.sweep
            fn = chunk_function(config, model, sw.n_steps, sw.capacity)
            self.fns[g] = (config, fn, TRACE_COUNTS[(config, model)])
            self.stats[g] = {
                "compile_s": 0.0, "compile_ahead_s": 0.0, "compile_wait_s": 0.0,
                "run_s": 0.0, "runs": 0, "chunks": 0,
            }  # fmt: skip
        return self.fns[g]

    def _compile(self, i: int, device: Any):
        """Trace and compile chunk i's group for ``device`` (main thread or ahead)."""
        g = self.todo[i][0]
        t0 = time.perf_counter()
        with self.lock:
            config, fn, _ = self._function(g)
        placement = jax.sharding.SingleDeviceSharding(device)
        shapes = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=placement),
            self.inputs(i),
        )
        compiled = fn.lower(*shapes).compile()
        with self.lock:
            COMPILE_COUNTS[(config, self.groups[g][0][1], str(device))] += 1
            seconds = time.perf_counter() - t0
            self.stats[g]["compile_s"] += seconds
            if threading.current_thread() is not threading.main_thread():
                self.stats[g]["compile_ahead_s"] += seconds
        return compiled

    def executable(self, i: int, device: Any):
        g = self.todo[i][0]
        if (g, device) not in self.compiled:
            ahead = self.ahead.pop((g, device), None)
            if ahead is not None:
                t0 = time.perf_counter()
                self.compiled[(g, device)] = ahead.result()
                self.stats[g]["compile_wait_s"] += time.perf_counter() - t0
            else:
                self.compiled[(g, device)] = self._compile(i, device)
        self._compile_next(i)
        return self.compiled[(g, device)]

    def _compile_next(self, i: int) -> None:
        """Start compiling, on the compile thread, the next group that chunks after
        i need on their device, so that it compiles while chunk i runs."""
        if self.pool is None:
            return
        for j in range(i + 1, len(self.todo)):
            g, device = self.todo[j][0], self.devices[j % len(self.devices)]
            if (g, device) in self.compiled or (g, device) in self.ahead:
                continue
            self.ahead[(g, device)] = self.pool.submit(self._compile, j, device)
            return
        # Every group is compiled or on its way: then what comes after the runs.
        for job in self.after:
            self.pool.submit(_quietly, job)
        self.after = []

    def write(self, i: int, metrics: Any) -> None:
        chunk = self.todo[i]
        g, c, p, _ = chunk
        self.results[(g, c)] = store.write_chunk(self.out, chunk, metrics)
        self.stats[g]["runs"] += len(p)
        self.stats[g]["chunks"] += 1
        if self.bar is not None:
            self.bar.set_postfix_str(self.sweep.points[int(p[0])].label, refresh=False)
            self.bar.update(len(p))

    def wave_done(self, wave: list[int], seconds: float) -> None:
        # The wave's wall time (its compilations came before), shared by its chunks.
        for i in wave:
            self.stats[self.todo[i][0]]["run_s"] += seconds / len(wave)

    def run(self, devices: Sequence[Any]) -> list[dict[str, Any]]:
        """Run every chunk; the per-group timing entries."""
        mesh = sharding.device_mesh(max(1, min(len(devices), len(self.todo))))
        self.devices = list(mesh.devices.flat)
        if COMPILE_AHEAD and len(self.todo) > 1:
            self.pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="ttavo-compile"
            )
        try:
            sharding.run_waves(
                self.executable, self.inputs, range(len(self.todo)), mesh,
                self.write, per_chunk=True, on_wave=self.wave_done,
            )  # fmt: skip
        except BaseException:
            # Ctrl-C or an error: drop what has not started, and wait for the
            # compilation in progress (XLA cannot cancel it) before unwinding.
            if self.pool is not None:
                self.pool.shutdown(wait=True, cancel_futures=True)
            raise
        if self.pool is not None:
            t0 = time.perf_counter()
            self.pool.shutdown(wait=True)  # the compilations for after the runs
            self.after_wait_s = time.perf_counter() - t0
        return [self._group_entry(g) for g in sorted(self.stats)]

    def _group_entry(self, g: int) -> dict[str, Any]:
        (config, model), members = self.groups[g]
        windowed_config, _, traces_before = self.fns[g]
        st, n_steps = self.stats[g], self.sweep.n_steps
        run_s = st["run_s"]
        return {
            "config": dataclasses.asdict(config),
            "model": model,
            "points": [self.sweep.points[j].label for j in members],
            "chunks": st["chunks"],
            "traces": TRACE_COUNTS[(windowed_config, model)] - traces_before,
            "compilations": sum(1 for gg, _ in self.compiled if gg == g),
            "compile_s": round(st["compile_s"], 3),
            "compile_ahead_s": round(st["compile_ahead_s"], 3),
            "compile_wait_s": round(st["compile_wait_s"], 3),
            "run_s": round(run_s, 3),
            "runs": st["runs"],
            "runs_per_s": round(st["runs"] / run_s, 3) if run_s else None,
            "scenario_steps_per_s": round(st["runs"] * n_steps / run_s, 1)
            if run_s
            else None,
        }


def _quietly(job) -> None:
    """Run a compilation ahead of need; a failure shows when the job is needed."""
    try:
        job()
    except Exception:  # noqa: BLE001 - the real call compiles again and raises
        pass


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
        runner = _ChunkRunner(sweep, out, todo, (params_all, scen), results, bar, after)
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
