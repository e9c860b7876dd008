"""Sweeps: parameter points × encounters run in chunks; the table, report and sets.

Entry point: :func:`run_sweep` (``ttavo sweep``); :func:`export_scenario` (``--export``)
"""

from ttavo_jax.studies.sweep.engine import export_scenario, run_sweep
from ttavo_jax.studies.sweep.result import SweepResult
from ttavo_jax.studies.sweep.table import report_inputs

__all__ = ["SweepResult", "export_scenario", "report_inputs", "run_sweep"]
