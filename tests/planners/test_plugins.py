"""User planners: the three ways in, and every bad plug-in's one-line error.

* ``path/to/file.py:object`` and ``package.module:object`` load the same planner;
  the entry-point group ``ttavo_jax.planners`` makes an installed name work;
* a plug-in that fails to import, lacks the attribute, is not a Planner, returns the
  wrong structure, shape or dtype, changes its state's structure, or raises gets
  ``error: PLANNER: message`` on one line, exit code 2, no traceback, and no output
  file (``ttavo simulate`` in-process, as the console script runs it).
"""

from __future__ import annotations

import sys
import textwrap

import pytest

from ttavo_jax.cli.main import main
from ttavo_jax.planners import registry

HEADER = """
import jax.numpy as jnp
from ttavo_jax import Command, Planner

def init(params, obs):
    return {"k": jnp.int32(0)}

def ok(params, obs, state, dt):
    return Command(jnp.asarray(0.5), jnp.asarray(0.0), obs.tether_length), state
"""

BAD = {
    "import_fails": ("raise RuntimeError('no licence server')", "X", "cannot import"),
    "no_attribute": ("", "MISSING", "has no attribute 'MISSING'"),
    "not_a_planner": ("X = ok", "X", "not a ttavo_jax.Planner"),
    "three_outputs": (
        "X = Planner('x', init, lambda p, o, s, dt: (ok(p, o, s, dt)[0], s, 1))",
        "X",
        "step must return (Command, state)",
    ),
    "not_a_command": (
        "X = Planner('x', init, lambda p, o, s, dt: ((1.0, 0.0, 22.5), s))",
        "X",
        "not a Command",
    ),
    "wrong_shape": (
        "X = Planner('x', init, lambda p, o, s, dt: "
        "(Command(jnp.zeros(2), jnp.asarray(0.0), o.tether_length), s))",
        "X",
        "Command.speed has shape (2,), expected ()",
    ),
    "wrong_dtype": (
        "X = Planner('x', init, lambda p, o, s, dt: "
        "(Command(jnp.int32(1), jnp.asarray(0.0), o.tether_length), s))",
        "X",
        "Command.speed must be a float array",
    ),
    "state_changes": (
        "X = Planner('x', init, lambda p, o, s, dt: (ok(p, o, s, dt)[0], {'k': 1.0}))",
        "X",
        "a state leaf changed",
    ),
    "raises": (
        "def bad(p, o, s, dt):\n    raise ValueError('gain must be set')\n"
        "X = Planner('x', init, bad)",
        "X",
        "step failed: ValueError: gain must be set",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_plugin_one_line_error(case, tmp_path, capsys, monkeypatch):
    body, attr, fragment = BAD[case]
    path = tmp_path / f"{case}.py"
    path.write_text(HEADER + textwrap.dedent(body) + "\n")
    out = tmp_path / "run.npz"
    monkeypatch.chdir(tmp_path)
    reference = f"{case}.py:{attr}"
    code = main(
        ["simulate", "builtin:paper", "--planner", reference, "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {reference}: "), err
    assert fragment in lines[0], err
    assert "Traceback" not in err
    assert not out.exists()


def test_unknown_name_names_the_option(capsys):
    code = main(["simulate", "builtin:paper", "--planner", "mpc"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("error: command line: --planner: unknown planner 'mpc'"), err


GOOD = HEADER + "PLANNER = Planner('good', init, ok, description='test planner')\n"


def test_file_module_and_entry_point_load_the_same_planner(tmp_path, monkeypatch):
    package = tmp_path / "their_planner"
    package.mkdir()
    (package / "__init__.py").write_text(GOOD)
    dist = tmp_path / "their_planner-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: their-planner\n")
    (dist / "entry_points.txt").write_text(
        "[ttavo_jax.planners]\ntheir-name = their_planner:PLANNER\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.load.cache_clear()
    try:
        by_module = registry.load("their_planner:PLANNER")
        by_name = registry.load("their-name")
        by_file = registry.load(f"{package / '__init__.py'}:PLANNER")
        assert by_module is by_name
        assert by_file.name == by_module.name == "good"
        assert "their-name" in registry.known()
    finally:
        registry.load.cache_clear()
        sys.modules.pop("their_planner", None)


def test_a_file_planner_runs_through_simulate(tmp_path, capsys, monkeypatch):
    (tmp_path / "mine.py").write_text(GOOD)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run.npz"
    args = ["simulate", "builtin:paper", "--planner", "mine.py:PLANNER"]
    code = main([*args, "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert '"planner": "mine.py:PLANNER"' in captured.out
    assert out.exists()
    code = main(["planners", "mine.py:PLANNER"])
    assert code == 0
    assert "mine.py:PLANNER: test planner" in capsys.readouterr().out
