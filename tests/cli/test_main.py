"""The ``ttavo`` parser tree: help, version, one-line errors, Ctrl-C, lazy commands."""

from __future__ import annotations

import os
import subprocess
import sys
import types

from cli_data import ROOT, run_cli

import ttavo_jax
from ttavo_jax import cli
from ttavo_jax.cli import simulate as simulate_cmd


def test_no_command_prints_help(capsys):
    code, out, err = run_cli(capsys)
    assert code == 0 and err == ""
    assert out.startswith("usage: ttavo")
    for command in ("simulate", "paper"):
        assert command in out


def test_version(capsys):
    code, out, _ = run_cli(capsys, "--version")
    assert code == 0
    assert out.strip() == f"ttavo {ttavo_jax.__version__}"
    assert ttavo_jax.__version__[0].isdigit()


def test_argparse_errors_are_one_line(capsys):
    for argv, expected in (
        (["bogus"], "error: command line: COMMAND: invalid choice: 'bogus'"),
        (["--bogus"], "error: command line: (arguments): unrecognized"),
        (["simulate", "--model", "dwa"], "error: command line: --model: invalid"),
        (["simulate"], "error: command line: SCENARIO: required"),
        (["paper", "--x64=3"], "error: command line: --x64: ignored explicit"),
    ):
        code, out, err = run_cli(capsys, *argv)
        assert code == 2, argv
        assert err.count("\n") == 1 and err.startswith(expected), (argv, err)
        assert "usage:" not in err and "Traceback" not in err


def test_ctrl_c_is_one_line_exit_130(capsys, monkeypatch, tmp_path):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(simulate_cmd, "run", interrupted)
    code, out, err = run_cli(capsys, "simulate", tmp_path / "s.toml")
    assert (code, out, err) == (130, "", "interrupted\n")


def test_command_modules_are_lazy_and_optional(capsys, monkeypatch):
    """A command module is found by name; a missing one is skipped without error."""
    seen = []
    fake = types.ModuleType("ttavo_jax.cli.bench")

    def register(subparsers):
        p = subparsers.add_parser("bench", help="fake")
        p.add_argument("--batch", type=int)
        p.set_defaults(run=lambda args: seen.append(args.batch) or 0)

    fake.register = register
    monkeypatch.setitem(sys.modules, "ttavo_jax.cli.bench", fake)
    assert cli.main(["bench", "--batch", "8"]) == 0
    assert seen == [8]
    # a command whose module is missing is left out of the tree: one line, exit 2
    monkeypatch.setitem(sys.modules, "ttavo_jax.cli.tune", None)
    code, out, err = run_cli(capsys, "tune", "--x")
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("error: command line: COMMAND: invalid choice: 'tune'")
    assert run_cli(capsys)[0] == 0  # the rest of the tree still builds


def test_import_changes_no_global_state():
    """Importing the package (and the CLI) leaves os.environ and jax_enable_x64."""
    code = (
        "import os, jax\n"
        "before, x64 = dict(os.environ), jax.config.jax_enable_x64\n"
        "import ttavo_jax, ttavo_jax.cli, ttavo_jax.studies.run.paper\n"
        "import ttavo_jax.studies.run.simulate, ttavo_jax.studies.figures.run\n"
        "changed = set(os.environ.items()) ^ set(before.items())\n"
        "assert not changed, changed\n"
        "assert jax.config.jax_enable_x64 == x64\n"
        "from jax._src import xla_bridge\n"
        "assert not xla_bridge.backends_are_initialized()\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "ok\n"


def test_entry_point_applies_determinism(tmp_path):
    """``ttavo`` sets --xla_cpu_max_isa=AVX before JAX starts (and records it)."""
    code = (
        "import os, sys\n"
        "from ttavo_jax.cli import main\n"
        "from ttavo_jax.runtime import provenance\n"
        "assert main(['--version']) == 0\n"
        "print(os.environ['XLA_FLAGS'], provenance()['determinism'])\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",)}
    env.pop("TTAVO_ALLOW_FMA", None)
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env,
        timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1] == "--xla_cpu_max_isa=AVX avx"
