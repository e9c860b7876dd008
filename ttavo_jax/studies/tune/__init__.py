"""Tuning: gradient descent through the soft planner, evaluated with the hard planner.

Entry point: :func:`run_tuning` (``ttavo tune``).
"""

from ttavo_jax.studies.tune.engine import TuneResult, run_tuning
from ttavo_jax.studies.tune.evaluate import evaluation_table

__all__ = ["TuneResult", "evaluation_table", "run_tuning"]
