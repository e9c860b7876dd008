"""The ``ttavo`` command line: simulate, paper, errors, lazy subcommands."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from ttavo_jax import cli
from ttavo_jax.io.trajectory import load_trajectory
from ttavo_jax.core.types import PARAM_KEYS, STATIC_KEYS

ROOT = Path(__file__).resolve().parents[2]

# 40 s (400 steps) like tests/test_rollout.py, so the compiled rollout is shared.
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
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# Each: the scenario text and the key its error must name.
MALFORMED = {
    "missing-key": (replace("dt = 0.1\n", ""), "scenario.dt"),
    "unknown-key": (replace("[usv]\n", "[usv]\ncolour = 'red'\n"), "usv.colour"),
    "bool-is-not-a-number": (
        replace("duration = 40.0", "duration = true"),
        "scenario.duration",
    ),
    "string-for-number": (replace("speed = 1.2", "speed = '1.2'"), "hrov.speed"),
    "nan": (replace("length = 6.0", "length = nan"), "obstacle[0].length"),
    "inf": (replace("dt = 0.1", "dt = inf"), "scenario.dt"),
    "negative-size": (replace("beam = 3.0", "beam = -3.0"), "obstacle[0].beam"),
    "zero-dt": (replace("dt = 0.1", "dt = 0.0"), "scenario.dt"),
    "negative-duration": (
        replace("duration = 40.0", "duration = -40.0"),
        "scenario.duration",
    ),
    "tether-shorter-than-depth": (
        GOOD + "[params]\ntether_length_nominal = 12.0\n",
        "params.tether_length_nominal",
    ),
    "empty-route": (
        replace("route = [[0.0, 0.0], [30.0, 0.0], [30.0, 60.0]]", "route = []"),
        "hrov.route",
    ),
    "waypoint-not-a-pair": (
        replace("[30.0, 60.0]]", "[30.0, 60.0, 1.0]]"),
        "hrov.route[2]",
    ),
    "position-not-a-triple": (
        replace("position = [0.0, 0.0, 0.0]", "position = [0.0, 0.0]"),
        "usv.position",
    ),
    "too-many-obstacles": (
        GOOD + GOOD[GOOD.index("[[obstacle]]") :] * 4,
        "obstacle",
    ),
    "bad-planner": (replace('planner = "tta-vo"', 'planner = "dwa"'), "planner"),
    "bad-model": (replace("[usv]\n", "[usv]\nmodel = 'mpc'\n"), "usv.model"),
    "release-threshold": (
        GOOD + "[params]\nrelease_threshold = 1.2\n",
        "params.release_threshold",
    ),
    "speed-min-above-max": (
        GOOD + "[params]\nspeed_min = 1.0\nspeed_max = 0.5\n",
        "params.speed_min",
    ),
    "horizon-zero": (GOOD + "[params]\nhorizon = 0\n", "params.horizon"),
    "negative-rate": (GOOD + "[params]\nrelease_rate = -0.1\n", "params.release_rate"),
    "depth-layers": (GOOD + "[params]\ndepth_layers = 1\n", "params.depth_layers"),
    "toml-syntax": (replace("dt = 0.1", "dt = 0.1.2"), "(toml syntax)"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_scenario_exit_2(case, tmp_path, capsys):
    text, key = MALFORMED[case]
    path = write(tmp_path, text, f"{case}.toml")
    out = tmp_path / "out.npz"
    code, stdout, stderr = run_cli(capsys, "simulate", path, "--out", out)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"error: {path}: {key}: "), lines[0]
    assert "Traceback" not in stderr
    assert not out.exists()


def test_missing_file_and_bad_arguments(tmp_path, capsys):
    code, _, err = run_cli(capsys, "simulate", tmp_path / "nope.toml")
    assert code == 2 and err.startswith(f"error: {tmp_path / 'nope.toml'}: (file): ")
    good = write(tmp_path, GOOD)
    cases = [
        (["--set", "horizon=-1"], "error: --set: horizon: must be > 0"),
        (["--set", "horizon"], "error: --set: horizon: expected NAME=VALUE"),
        (["--set", "planner=dwa"], "error: --set: planner: must be one of"),
        (["--set", "heading_samples=1.5"], "error: --set: heading_samples: expected"),
        (["--params", tmp_path / "none.toml"], "none.toml: (file): file not found"),
        (["--planner", "dwa"], "error: command line: --planner: invalid choice"),
        (["--bogus"], "error: command line: (arguments): unrecognized"),
        (["--out", tmp_path / "no" / "t.npz"], "t.npz: --out: directory"),
        (["--out", tmp_path], ": --out: is a directory"),
        (["--plot", tmp_path / "no" / "f.png"], "f.png: --plot: directory"),
    ]
    params = write(tmp_path, "[params]\nrisk_distance = -5\n", "p.toml")
    cases.append((["--params", params], f"error: {params}: params.risk_distance: "))
    for extra, expected in cases:
        code, _, err = run_cli(capsys, "simulate", good, *extra)
        assert code == 2, extra
        assert err.count("\n") == 1 and expected in err, (extra, err)
    code, _, err = run_cli(capsys)
    assert code == 2 and err.startswith("error: command line: ")
    code, _, err = run_cli(capsys, "simulate", "builtin:nope")
    assert code == 2 and err.startswith("error: builtin:nope: (file): no such")


def test_bad_input_never_touches_existing_output(tmp_path, capsys):
    out = tmp_path / "old.npz"
    out.write_bytes(b"previous result")
    bad = write(tmp_path, replace("dt = 0.1", "dt = -0.1"), "bad.toml")
    assert run_cli(capsys, "simulate", bad, "--out", out)[0] == 2
    good = write(tmp_path, GOOD)
    code, _, _ = run_cli(
        capsys, "simulate", good, "--out", out, "--plot", tmp_path / "x" / "f.png"
    )
    assert code == 2  # the plot path is checked before simulating
    assert out.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "bad.toml",
        "old.npz",
        "s.toml",
    ]


def test_simulate_writes_trajectory_and_prints_metrics(tmp_path, capsys, monkeypatch):
    scenario = write(tmp_path, GOOD)
    params = write(tmp_path, "[params]\nhorizon = 6.0\nrisk_distance = 25\n", "p.toml")
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run_cli(
        capsys,
        "simulate",
        scenario,
        "--params",
        params,
        "--set",
        "horizon=7.5",
        "--set",
        "weight_speed=0",
        "--plot",
        "fig.png",
    )
    assert code == 0, err
    for label in (
        "d_bd,min",
        "vessel 2",
        "m_tet,min",
        "L_max reached",
        "time in release",
        "emergency steps",
        "hull clearance min",
        "tracking error",
        "safe",
    ):
        assert label in stdout
    d = load_trajectory(tmp_path / "s.npz")  # default: ./<scenario stem>.npz
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    k, n = 400, 2
    shapes = {
        "t": (k,), "p_usv": (k, 3), "v_usv": (k, 2), "p_hrov": (k, 3),
        "v_hrov": (k, 2), "p_obs": (k, n, 3), "v_obs": (k, n, 2), "psi_obs": (k, n),
        "obs_dims": (n, 3), "obs_active": (n,), "v_nom": (k, 2), "v_cmd": (k, 2),
        "psi_cmd": (k,), "mode": (k,), "release": (k,), "L_tet": (k,),
        "r_disc": (k, n), "r_tether": (k, n), "d_bd": (k, n), "m_tet": (k,),
    }  # fmt: skip
    for key, shape in shapes.items():
        assert d[key].shape == shape, key
    assert d["release"].dtype == bool and set(np.unique(d["mode"])) <= {0, 1, 2}
    np.testing.assert_allclose(d["obs_dims"], [[6.0, 3.0, 1.5], [4.0, 2.0, 1.0]])
    p = d["params"]
    assert set(PARAM_KEYS) | set(STATIC_KEYS) <= set(p)
    assert p["horizon"] == 7.5 and p["risk_distance"] == 25.0  # --set wins
    assert (p["dt"], p["planner"], p["model"], p["speed"]) == (
        0.1,
        "tta-vo",
        "kinematic",
        1.2,
    )
    assert p["route"] == [[0.0, 0.0], [30.0, 0.0], [30.0, 60.0]]
    assert d["metrics"]["steps"] == 400
    assert f"{d['metrics']['m_tet_min']:.2f}" in stdout


def test_external_commands_are_lazy(capsys, monkeypatch):
    seen = []
    fake = types.ModuleType("ttavo_jax.bench")
    fake.cli_main = lambda argv: seen.append(argv) or 0
    monkeypatch.setitem(sys.modules, "ttavo_jax.bench", fake)
    assert cli.main(["bench", "--batch", "8"]) == 0
    assert seen == [["--batch", "8"]]
    monkeypatch.setitem(sys.modules, "ttavo_jax.tuning", None)  # import fails
    code, _, err = run_cli(capsys, "tune", "--x")
    assert code == 2 and "ttavo_jax.tuning is not available" in err
    assert err.count("\n") == 1


def test_subprocess_error_has_no_traceback(tmp_path):
    bad = write(tmp_path, replace("beam = 3.0", "beam = true"), "bad.toml")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "ttavo_jax.cli", "simulate", str(bad)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2
    assert (
        proc.stderr
        == f"error: {bad}: obstacle[0].beam: expected a number, got a boolean\n"
    )
    assert proc.stdout == ""


def test_paper_command(tmp_path, capsys):
    """The full 250 s paper scenario, four runs (≈ 1 min on 2 CPU cores)."""
    out = tmp_path / "paper"
    code, stdout, err = run_cli(capsys, "paper", "--out", out)
    assert code == 0, err
    expected = {
        "summary.json", "table.md", "fig5b_trajectories_tta-vo.png",
        "fig5b_trajectories_tta-vo_ext.png", "fig5b_trajectories_planar-vo.png",
        "fig5b_trajectories_basic-vo.png", "fig6a_tether_length.png",
        "fig6b_boundary_distance.png", "fig6b_boundary_distance_ext.png",
        "fig7_ablation.png", "failure_mechanisms.png", "failure_mechanisms_ext.png",
        "traj_basic-vo.npz", "traj_planar-vo.npz", "traj_tta-vo.npz",
        "traj_tta-vo_ext.npz",
    }  # fmt: skip
    assert expected <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    runs = summary["runs"]
    assert set(runs) == {"basic-vo", "planar-vo", "tta-vo", "tta-vo+ext"}
    tta = runs["tta-vo"]
    # SPEC §4: the literal method fails in the paper scenario (a result, not a bug)
    assert tta["d_bd_min_per_obstacle"][0] == pytest.approx(-13.6, abs=0.3)
    assert tta["m_tet_min"] == pytest.approx(-99.0, abs=3.0)
    assert 1150 <= tta["emergency_steps"] <= 1300
    assert not any(r["safe"] for r in runs.values())
    assert runs["tta-vo+ext"]["params"]["emergency"] == "max-clearance"
    assert runs["planar-vo"]["tether_length_max"] == pytest.approx(22.5)
    for name in ("paper tta-vo (Gazebo)", "ours tta-vo", "ours basic-vo"):
        assert name in stdout
    assert "| 2.20 | 3.40 | 1.90 |" in stdout  # the paper's row
