"""Throughput benchmark: ``python sweeps/bench.py [--json] [--profile] …`` is
``ttavo bench …`` (docs/results/performance.md)."""

import sys

from ttavo_jax.cli import main

sys.exit(main(["bench", *sys.argv[1:]]))
