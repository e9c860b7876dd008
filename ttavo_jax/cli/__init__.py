"""The ``ttavo`` command line: one parser tree (:mod:`ttavo_jax.cli.main`), one module
per command (``simulate``, ``paper``, ``sweep``, ``tune``, ``bench``, ``avoid``), each
parsing its options, calling a workflow of :mod:`ttavo_jax.studies` and printing."""

from ttavo_jax.cli.main import main

__all__ = ["main"]
