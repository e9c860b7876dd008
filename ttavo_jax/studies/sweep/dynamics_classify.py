"""Classify one physical setting (USV model) of a sweep into its avoidability cache.

Usage: ``python -m ttavo_jax.studies.sweep.dynamics_classify SWEEP.toml OUT_DIR
MODEL``. Runs the sweep's
own classification (``studies.avoid_batch.classify_batch``, the same cache file
``OUT_DIR/avoidability_<g>.npz`` and digest as ``ttavo sweep``) for the physical setting
whose model is MODEL, encounters in order, saved every 25. Several settings can so be
classified in parallel processes (docs/results/dynamics.md), and a later ``ttavo sweep``
with the same ``--out`` resumes from these caches.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ttavo_jax.config.sweep import load_sweep
from ttavo_jax.runtime import deterministic_cpu
from ttavo_jax.studies.avoid.batch import classify_batch, digest_of, physical_key
from ttavo_jax.studies.sweep.avoid import _point_physical, physical_groups
from ttavo_jax.studies.sweep.engine import generate_scenarios


def main(path: str, out: str, model: str) -> None:
    deterministic_cpu()
    sweep = load_sweep(path)
    scenarios, _ = generate_scenarios(sweep)
    for g, points in enumerate(physical_groups(sweep)):
        config, params, m = _point_physical(sweep, points[0])
        if m != model:
            continue
        key = physical_key(config, sweep.points[points[0]].values, m)
        print(f"setting {g}: model {m}, points {points}", flush=True)
        classify_batch(
            config,
            params,
            scenarios,
            sweep.n_steps,
            m,
            cache=Path(out) / f"avoidability_{g}.npz",
            digest=digest_of(sweep.config_hash, key),
        )


if __name__ == "__main__":
    main(*sys.argv[1:4])
