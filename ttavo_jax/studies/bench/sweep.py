"""What a user waits for in ``ttavo sweep`` (``ttavo bench --sweep [N]``).

Runs the built-in default sweep (its first N encounters if N is given, so the
sweep's own chunk size shrinks with it) into a temporary folder, as ``ttavo sweep``
would, and splits its wall time into phases from the sweep's own ``timing.json``:

* ``compile_s``: what the main thread spent compiling or waiting for a compilation
  (the critical path; ``compile_thread_s`` is the time the compile thread spent
  compiling ahead, beside the runs);
* ``generation_s``: the rest of the sweep's compute phase (the encounters, the
  chunk files);
* ``runs_s``: the chunks' waves;
* ``classification_s``: the avoidability classification (docs/avoidability.md),
  with what the sweep still waited for its compilations after the runs;
* ``outputs_s``: the results, summary, report and its figures;
* ``total_s``: the whole call, scenario generation included.

The persistent compilation cache is whatever the command uses (``ttavo`` turns it
on; ``TTAVO_NO_CACHE=1`` for a cold run); the record says which folder and how many
entries it held before the run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ttavo_jax.runtime import provenance


def _cache_entries() -> tuple[str | None, int]:
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not path or not Path(path).is_dir():
        return path, 0
    return path, sum(1 for _ in Path(path).iterdir())


def run_sweep_benchmark(
    scenarios: int | None, log: Callable[[str], None]
) -> dict[str, Any]:
    """Run the default sweep (or its first ``scenarios`` encounters); the phases."""
    from ttavo_jax.config.sweep import load_sweep
    from ttavo_jax.studies.sweep import run_sweep

    sweep = load_sweep(None)
    if scenarios is not None and scenarios < sweep.scenarios:
        sweep = dataclasses.replace(
            sweep, scenarios=scenarios, chunk_size=min(sweep.chunk_size, scenarios)
        )
    cache, entries = _cache_entries()
    log(
        f"default sweep: {len(sweep.points)} points × {sweep.scenarios} encounters, "
        f"avoidability {'on' if sweep.avoidability else 'off'}; cache {cache} "
        f"({entries} entries)"
    )
    load = _load()
    with tempfile.TemporaryDirectory(prefix="ttavo-bench-sweep-") as tmp:
        start = time.perf_counter()
        run_sweep(sweep, Path(tmp) / "out", progress=False)
        total = time.perf_counter() - start
        timing = json.loads((Path(tmp) / "out" / "timing.json").read_text())
    session = timing[-1] if isinstance(timing, list) else timing
    session = session.get("sessions", [session])[-1]
    groups = session["groups"]
    ahead = sum(g.get("compile_ahead_s", 0.0) for g in groups)
    waited = sum(g.get("compile_wait_s", 0.0) for g in groups)
    critical = sum(g["compile_s"] for g in groups) - ahead + waited
    runs = sum(g["run_s"] for g in groups)
    # The classification's compilations that the runs did not hide are its own.
    after = session.get("after_compile_wait_s", 0.0)
    classify = session.get("avoidability_s", 0.0) + after
    record = {
        "benchmark": "sweep",
        "encounters": sweep.scenarios,
        "points": len(sweep.points),
        "n_steps": sweep.n_steps,
        "groups": len(groups),
        "total_s": total,
        "compute_s": session["total_s"],
        "compile_s": critical,
        "compile_thread_s": ahead,
        "generation_s": session["total_s"] - runs - critical - after,
        "runs_s": runs,
        "classification_s": classify,
        "outputs_s": total - session["total_s"] - classify,
        "scenario_steps_per_s": sweep.scenarios
        * len(sweep.points)
        * sweep.n_steps
        / runs
        if runs
        else None,
        "cache": cache,
        "cache_entries_before": entries,
        "load_average": [load, _load()],
        "provenance": provenance(),
    }
    return record


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def format_sweep(record: dict[str, Any]) -> str:
    """The record as a few text lines."""
    r = record
    return "\n".join(
        [
            f"default sweep, {r['points']} points × {r['encounters']} encounters × "
            f"{r['n_steps']} steps: {r['total_s']:.1f} s wall",
            f"  compile (critical path)  {r['compile_s']:7.1f} s  "
            f"({r['groups']} groups; {r['compile_thread_s']:.1f} s compiled ahead on "
            "the compile thread)",
            f"  runs                     {r['runs_s']:7.1f} s  "
            + (
                f"({r['scenario_steps_per_s']:,.0f} scenario-steps/s)"
                if r["scenario_steps_per_s"]
                else ""
            ),
            f"  generation, chunk files  {r['generation_s']:7.1f} s",
            f"  classification           {r['classification_s']:7.1f} s",
            f"  outputs and report       {r['outputs_s']:7.1f} s",
            f"  cache: {r['cache']} ({r['cache_entries_before']} entries before); "
            f"load average {r['load_average'][0]} → {r['load_average'][1]}",
        ]
    )
