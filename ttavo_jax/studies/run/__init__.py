"""One closed-loop run of a scenario file, and the paper's experiment (four such runs).

Entry points: :func:`simulate_spec` (``ttavo simulate``), :func:`run_paper` (``paper``).
"""

from ttavo_jax.studies.run.paper import (
    PAPER_EXTENSIONS,
    PAPER_FIGURES,
    format_paper_table,
    paper_runs,
    run_paper,
)
from ttavo_jax.studies.run.simulate import (
    dtype_name,
    figure_bytes,
    format_metrics,
    reported_as,
    run_arrays,
    simulate_spec,
    trajectory_scenario,
    write_file,
)

__all__ = [
    "PAPER_EXTENSIONS",
    "PAPER_FIGURES",
    "dtype_name",
    "figure_bytes",
    "format_paper_table",
    "format_metrics",
    "paper_runs",
    "reported_as",
    "run_arrays",
    "run_paper",
    "simulate_spec",
    "trajectory_scenario",
    "write_file",
]
