"""Ahead-of-time compilation of the classification's kernels (``avoid.many``).

:func:`compile_jobs` gives one callable per kernel that :func:`avoid.many.classify_many`
runs, so that a sweep compiles them on its compile thread while the last chunks run.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.avoid.batch_kernels import (
    CEM_BATCH,
    CHECK_BATCH,
    _rows,
    _stack,
    _to64,
    cem_batch,
    margins_batch,
)
from ttavo_jax.avoid.certificate import maneuver_scores
from ttavo_jax.avoid.search import DEFAULT_SETTINGS, SearchSettings, base_maneuvers


def compile_jobs(
    config, params, scenarios, n_steps: int, model: str,
    settings: SearchSettings = DEFAULT_SETTINGS,
) -> list:  # fmt: skip
    """Callables, one per kernel, that compile ahead of time (``lower().compile()``,
    kept in ``jax.jit``'s own cache) what :func:`classify_many` runs on rows of
    ``scenarios`` (every kernel has one shape, whatever the batch), e.g. on a
    thread while something else runs."""
    from ttavo_jax.avoid import proof

    dt = float(np.asarray(scenarios.dt).reshape(-1)[0])
    duration = float(n_steps) * dt
    cands = base_maneuvers(duration, np.asarray(scenarios.usv_position).dtype)
    ms = _stack([_rows(cands, 0)] * CHECK_BATCH)
    check = _rows(scenarios, [0] * CHECK_BATCH)
    pairs = _rows(scenarios, [0] * CEM_BATCH)
    starts = _stack([_rows(cands, 0)] * CEM_BATCH)

    def stage1():
        args = (config, params, _rows(scenarios, 0), cands, n_steps, model)
        top = max(settings.verify_top, settings.cem_starts)
        maneuver_scores.lower(
            *args, settings.stride, settings.iterations, top
        ).compile()

    def cem_job(phases):
        def job():
            keys = jnp.stack(
                [jax.random.fold_in(jax.random.key(0), j) for j in range(CEM_BATCH)]
            )
            flags = np.ones(CEM_BATCH, bool)
            args = (config, params, pairs, starts, keys, flags, flags, n_steps, model)
            cem_batch.lower(*args, settings, duration, phases).compile()

        return job

    def stage3():
        margins_batch.lower(config, params, check, ms, n_steps, model).compile()

    def float64():
        with jax.enable_x64(True):  # host float64 rows, as ``_margins`` passes them
            every = list(range(CHECK_BATCH))
            args = (_to64(params), _rows(_to64(check), every), _rows(_to64(ms), every))
            margins_batch.lower(config, *args, n_steps, model).compile()

    def prove():
        one = _rows(scenarios, 0)
        with jax.enable_x64(True):
            args = (proof._float64(params), proof._float64(one))
            static = dict(n_steps=n_steps, model=model, grid=proof.GRID_CELLS)
            static.update(macro=proof.MACRO_STEPS, margin=float(proof.MARGIN_M))
            proof._prove_jit.lower(*args, **static).compile()

    jobs = [stage1, stage3, float64, cem_job(2), prove]
    return jobs + ([cem_job(3)] if settings.taut else [])
