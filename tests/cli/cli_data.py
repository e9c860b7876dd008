"""Shared scenario text and helpers of the command-line tests."""

from __future__ import annotations

from pathlib import Path

from ttavo_jax import cli

ROOT = Path(__file__).resolve().parents[2]

# 40 s (400 steps): short enough that every test's rollout compiles once.
GOOD = """\
planner = "tta-vo"
[scenario]
duration = 40.0
dt = 0.1
[usv]
position = [0.0, 0.0, 0.0]
[hrov]
position = [0.0, 0.0, -15.0]
route = [[0.0, 0.0], [30.0, 0.0], [30.0, 60.0]]
speed = 1.2
[[obstacle]]
length = 6.0
beam = 3.0
draft = 1.5
speed = 0.6
heading_deg = 180.0
position = [40.0, 0.0, 0.0]
[[obstacle]]
length = 4.0
beam = 2.0
draft = 1.0
speed = 0.5
heading_deg = 90.0
position = [60.0, -30.0, 0.0]
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def replace(old: str, new: str, text: str = GOOD) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """``ttavo ARGV…`` in process: (exit code, stdout, stderr)."""
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err
