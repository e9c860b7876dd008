"""Throughput benchmark (issue 5): ``python sweeps/bench.py [--json] [--profile] …``."""

import sys

from ttavo_jax.bench import cli_main

sys.exit(cli_main(sys.argv[1:]))
