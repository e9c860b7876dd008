"""Cost of the avoidability classification (``ttavo bench --avoid N``).

Classifies the first N encounters of the built-in default sweep (its first point's
physical setting, as the sweep does) and reports the wall time: total, per encounter,
the compilation (first encounter) apart, and the class counts. The default sweep's
1,000 encounters are the budget of docs/avoidability.md ("Cost").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from ttavo_jax.runtime import provenance


def run_avoid_benchmark(n: int, log: Callable[[str], None]) -> dict[str, Any]:
    """Classify N default-sweep encounters; the timing record (JSON-able)."""
    from ttavo_jax.config.sweep import load_sweep
    from ttavo_jax.studies.avoid.batch import classify_batch
    from ttavo_jax.studies.sweep.engine import generate_scenarios

    sweep = load_sweep(None)
    n = min(int(n), sweep.scenarios)
    p = sweep.points[0]
    scen, _ = generate_scenarios(sweep, np.arange(n))
    dtype = jax.numpy.dtype(sweep.dtype)
    log(f"classifying {n} default-sweep encounters ({sweep.n_steps} steps each)")
    start = time.perf_counter()
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        if done[0] % 50 == 0:
            log(f"  {done[0]}/{n} ({time.perf_counter() - start:.0f} s)")

    data = classify_batch(
        p.config(), p.params(dtype), scen, sweep.n_steps, p.model, progress=tick
    )
    total = time.perf_counter() - start
    seconds = np.asarray(data["seconds"])
    classes = {c: int((data["cls"] == c).sum()) for c in np.unique(data["cls"])}
    return {
        "benchmark": "avoidability",
        "encounters": n,
        "n_steps": sweep.n_steps,
        "total_s": total,
        "first_s": float(seconds[0]),
        "per_encounter_s": float(seconds[1:].mean()) if n > 1 else float(seconds[0]),
        "per_encounter_max_s": float(seconds.max()),
        "projected_1000_s": float(
            seconds[0] + 999 * (seconds[1:].mean() if n > 1 else seconds[0])
        ),
        "classes": classes,
        "arguments": {
            a: int((data["argument"] == a).sum()) for a in np.unique(data["argument"])
        },
        "provenance": provenance(),
    }


def format_avoid(record: dict[str, Any]) -> str:
    """The record as a few text lines."""
    classes = ", ".join(f"{k} {v}" for k, v in record["classes"].items())
    return "\n".join(
        [
            f"avoidability of {record['encounters']} default-sweep encounters "
            f"({record['n_steps']} steps): {record['total_s']:.1f} s total",
            f"  first encounter (compilation included) {record['first_s']:.2f} s, then "
            f"{record['per_encounter_s']:.3f} s per encounter (max "
            f"{record['per_encounter_max_s']:.2f} s)",
            f"  projected for 1,000 encounters: {record['projected_1000_s']:.0f} s",
            f"  classes: {classes}",
            f"  provenance: {record['provenance'].get('device')}, ttavo_jax "
            f"{record['provenance'].get('ttavo_jax')}",
        ]
    )
