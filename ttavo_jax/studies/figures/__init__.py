"""Figures shared by the workflows: recorded runs drawn from their arrays (matplotlib).

Entry point: :func:`run_figure` (``ttavo simulate --plot``); :mod:`.run` holds the rest.
"""

from ttavo_jax.studies.figures.run import run_figure

__all__ = ["run_figure"]
