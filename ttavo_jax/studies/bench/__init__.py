"""Benchmarks: closed-loop throughput (against a NumPy baseline) and a per-part profile.

Entry points: :func:`run_benchmark`, :func:`run_profile`, :func:`run_avoid_benchmark`.
They are imported on first use (PEP 562), so that the default sizes
(:mod:`.defaults`) can be read without importing JAX.
"""

import importlib

from ttavo_jax.studies.bench.defaults import (
    DEFAULT_BATCHES,
    DEFAULT_CAPACITY,
    DEFAULT_SEED,
    DEFAULT_STEPS,
    NUMPY_SCENARIOS,
    PROFILE_BATCH,
)

_LAZY = {
    "format_avoid": "avoid",
    "run_avoid_benchmark": "avoid",
    "run_profile": "profile",
    "format_profile": "profile_report",
    "format_report": "throughput",
    "run_benchmark": "throughput",
}

__all__ = [
    "DEFAULT_BATCHES",
    "DEFAULT_CAPACITY",
    "DEFAULT_SEED",
    "DEFAULT_STEPS",
    "NUMPY_SCENARIOS",
    "PROFILE_BATCH",
    *sorted(_LAZY),
]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
