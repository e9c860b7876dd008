"""Tuning: gradient descent through the soft planner, evaluated with the hard planner.

Entry point: :func:`run_tuning` (``ttavo tune``).
"""

from ttavo_jax.studies.tune.engine import run_tuning
from ttavo_jax.studies.tune.evaluate import evaluation_table
from ttavo_jax.studies.tune.result import TuneResult

__all__ = ["TuneResult", "evaluation_table", "run_tuning"]
