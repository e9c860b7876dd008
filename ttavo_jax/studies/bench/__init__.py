"""Benchmarks: closed-loop throughput (against a NumPy baseline) and a per-part profile.

Entry points: :func:`run_benchmark`, :func:`run_profile`, :func:`run_avoid_benchmark`.
"""

from ttavo_jax.studies.bench.avoid import format_avoid, run_avoid_benchmark
from ttavo_jax.studies.bench.inputs import DEFAULT_SEED
from ttavo_jax.studies.bench.profile import PROFILE_BATCH, run_profile
from ttavo_jax.studies.bench.profile_report import format_profile
from ttavo_jax.studies.bench.throughput import (
    DEFAULT_BATCHES,
    DEFAULT_CAPACITY,
    DEFAULT_STEPS,
    NUMPY_SCENARIOS,
    format_report,
    run_benchmark,
)

__all__ = [
    "DEFAULT_BATCHES",
    "DEFAULT_CAPACITY",
    "DEFAULT_SEED",
    "DEFAULT_STEPS",
    "NUMPY_SCENARIOS",
    "PROFILE_BATCH",
    "format_avoid",
    "format_profile",
    "format_report",
    "run_avoid_benchmark",
    "run_benchmark",
    "run_profile",
]
