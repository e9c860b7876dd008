"""Avoidability of encounters: one encounter's reference plan, batches of them (cached).

Entry points: :func:`avoid_spec` (``ttavo avoid``), :func:`classify_batch` (batches).
"""

from ttavo_jax.studies.avoid.batch import classify_batch, physical_key
from ttavo_jax.studies.avoid.encounter import (
    avoid_spec,
    reference_arrays,
    summary_record,
)
from ttavo_jax.studies.avoid.figures import reference_figure

__all__ = [
    "avoid_spec",
    "classify_batch",
    "physical_key",
    "reference_arrays",
    "reference_figure",
    "summary_record",
]
