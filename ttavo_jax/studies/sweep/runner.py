"""Running a sweep's chunks (:class:`ChunkRunner`): one jitted function per static
group (:func:`chunk_function`), compiled once per device, the next group compiled ahead
on a thread while the current chunk runs (docs/results/performance.md), each chunk
written as soon as its wave is done. :mod:`ttavo_jax.studies.sweep.engine` drives it.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import os
import threading
import time
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.core.types import Config, Params
from ttavo_jax.sim import sharding
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.studies.sweep import chunks as store

# Traces of the chunk function per static combination, and its compilations per
# (static combination, device): one trace per combination and one executable per
# device that runs its chunks, whatever the chunk count (tests count both).
TRACE_COUNTS: collections.Counter = collections.Counter()
COMPILE_COUNTS: collections.Counter = collections.Counter()


def compile_ahead() -> bool:
    """Whether to compile the next static group on a thread while the current chunk
    runs (XLA's compiler is single-threaded; the run leaves part of the second core
    idle). ``TTAVO_COMPILE_AHEAD=0`` turns it off; read at each sweep, not at import.
    """
    return os.environ.get("TTAVO_COMPILE_AHEAD", "1") != "0"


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


def _take(tree: Any, index: np.ndarray) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


class ChunkRunner:
    """Runs chunks ``todo`` (plan order) in waves over ``devices``
    (:func:`sharding.run_waves`) and keeps the per-group timing.

    A wave takes the next chunk for each device, whatever their groups (a sweep of
    many one-chunk groups still fills every device). Each chunk file is written
    atomically as soon as its wave is done and its metrics stored in ``results``.
    A group's function is traced once and compiled once per device that gets one of
    its chunks, before the wave that first needs it is dispatched: by the main
    thread, or ahead on the compile thread while the previous wave runs
    (:func:`compile_ahead`: ``compile_ahead_s`` of its ``compile_s``, of which the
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
        # Compilation ahead (compile_ahead()): one thread compiles the next group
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
        if compile_ahead() and len(self.todo) > 1:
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
