"""Study workflows on top of the simulator: one run, the paper's experiment, sweeps,
tuning, benchmarks, their reports and figures.

Each workflow is a set of plain functions that notebooks, tests and the ``ttavo``
commands call alike; the command modules in :mod:`ttavo_jax.cli` only parse options,
call them and print. Submodules are imported on demand (nothing is imported here).
"""
