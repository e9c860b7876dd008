"""Shared sweep files and helpers of the sweep tests (config, studies, io, cli)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from fast_compile import xla_flags

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "smoke.toml"
# Subprocesses run without FMA instructions (the `ttavo` entry point's default, made
# explicit): XLA CPU contracts a·b + c into FMAs in vectorised loops, so float results
# would depend (by ulps) on the batch size; without FMA a sweep's batched run and
# `ttavo simulate`'s batch of one agree bit for bit.
ENV = {
    **os.environ,
    "PYTHONPATH": str(ROOT),
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": xla_flags(),
}

# A sweep small enough to run in-process in a few seconds per static combination.
TINY = """
[sweep]
name = "tiny"
scenarios = {scenarios}
seed = {seed}
duration = 1.0
dt = 0.1
chunk_size = {chunk}
dtype = "float64"

[generator]
vessels = [1, 2]
cpa_time = [2.0, 4.0]
start_distance = 5.0

[params]
heading_samples = 12
speed_samples = 3
boundary_samples = 8
depth_layers = 2
"""


def tiny(tmp_path: Path, grid: str, scenarios=3, seed=0, chunk=2, name="t.toml"):
    """Write the tiny sweep with ``grid`` appended; its path."""
    path = tmp_path / name
    text = TINY.format(scenarios=scenarios, seed=seed, chunk=chunk)
    path.write_text(text + textwrap.dedent(grid))
    return path


def cli_main(argv: list[str]) -> int:
    """``ttavo sweep ARGV`` in this process (the ``ttavo`` entry point)."""
    from ttavo_jax.cli import main

    return main(["sweep", *argv])


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "ttavo_jax.cli", *args]


def run_cli(*args: str, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    """``ttavo ARGS`` in a subprocess (no FMA, CPU)."""
    return subprocess.run(
        cli_command(*args),
        cwd=cwd or ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )
