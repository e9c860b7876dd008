"""Study workflows on top of the simulator, one sub-package per workflow.

- :mod:`.run`: one run (``ttavo simulate``), the paper's experiment (``ttavo paper``);
- :mod:`.sweep`: sweeps, their chunks, table, outputs, report, statistics and sets;
- :mod:`.tune`: tuning by gradient descent through the soft planner;
- :mod:`.bench`: throughput benchmark, NumPy baseline, profile and roofline;
- :mod:`.avoid`: avoidability of one encounter or a batch (``ttavo avoid``);
- :mod:`.figures`: figures of recorded runs that the workflows share.

Each sub-package's ``__init__`` names its entry point; notebooks, tests and the
``ttavo`` commands call them alike (the command modules in :mod:`ttavo_jax.cli` only
parse options, call them and print). Nothing is imported here.
"""
