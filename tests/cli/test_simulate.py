"""``ttavo simulate``: checks before simulating, trajectory file, --json, reruns."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from cli_data import GOOD, ROOT, replace, run_cli, write

from ttavo_jax.core.types import PARAM_KEYS, STATIC_KEYS
from ttavo_jax.io.trajectory import load_trajectory
from ttavo_jax.studies import run as run_module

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
        (["--set", "planner=dwa"], "error: --set: planner: unknown planner 'dwa'"),
        (["--set", "heading_samples=1.5"], "error: --set: heading_samples: expected"),
        (["--params", tmp_path / "none.toml"], "none.toml: (file): file not found"),
        (["--planner", "dwa"], "error: command line: --planner: unknown planner"),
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
    code, out, _ = run_cli(capsys)  # `ttavo` alone: help, exit 0 (test_main.py)
    assert code == 0 and out.startswith("usage: ttavo")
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


@pytest.mark.slow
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


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if anything is simulated."""

    def forbidden(*args, **kwargs):
        raise AssertionError("simulated before the outputs were checked")

    monkeypatch.setattr(run_module, "simulate_spec", forbidden)


@pytest.mark.parametrize(
    "plot, message",
    [
        ("fig.xyz", "--plot: unsupported figure format 'xyz' (one of "),
        ("fig.PNGX", "--plot: unsupported figure format 'pngx'"),
    ],
)
def test_bad_plot_format_before_simulating(
    tmp_path, capsys, no_simulation, plot, message
):
    good = write(tmp_path, GOOD)
    out = tmp_path / "t.npz"
    code, stdout, err = run_cli(
        capsys, "simulate", good, "--out", out, "--plot", tmp_path / plot
    )
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(f"error: {tmp_path / plot}: {message}"), err
    assert stdout == "" and not out.exists()


def test_unwritable_out_before_simulating(tmp_path, capsys, no_simulation):
    good = write(tmp_path, GOOD)
    code, stdout, err = run_cli(capsys, "simulate", good, "--out", "/proc/x.npz")
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(
        "error: /proc/x.npz: --out: directory '/proc' is not writable"
    )
    code, _, err = run_cli(
        capsys, "simulate", good, "--out", tmp_path / "t.npz", "--plot", "/proc/f.png"
    )
    assert code == 2 and err.startswith("error: /proc/f.png: --plot: directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]  # no probe left


def test_list_builtins(capsys):
    code, out, err = run_cli(capsys, "simulate", "--list")
    assert code == 0 and err == ""
    names = out.split()
    assert "builtin:paper" in names
    assert all(n.startswith("builtin:") for n in names)


def test_json_and_rerun_from_trajectory(tmp_path, capsys, monkeypatch):
    """--json prints one object at full precision; TRAJ.npz reruns it exactly."""
    monkeypatch.chdir(tmp_path)
    scenario = write(tmp_path, GOOD)
    code, out, err = run_cli(
        capsys, "simulate", scenario, "--set", "horizon=7.5", "--json"
    )
    assert code == 0, err
    record = json.loads(out)  # the whole of stdout is one JSON object
    saved = load_trajectory(tmp_path / "s.npz")
    assert record["metrics"] == saved["metrics"]  # float equality, no rounding
    assert record["trajectory"] == "s.npz" and record["dtype"] == "float32"
    assert saved["params"]["dtype"] == "float32" and saved["params"]["horizon"] == 7.5
    assert saved["params"]["provenance"]["ttavo_jax"]

    code, out, err = run_cli(capsys, "simulate", "s.npz", "--json")
    assert code == 0, err
    rerun = json.loads(out)
    assert rerun["trajectory"] == "s_rerun.npz"  # the input is not overwritten
    assert rerun["metrics"] == record["metrics"]
    again = load_trajectory(tmp_path / "s_rerun.npz")
    assert again["params"]["horizon"] == 7.5
    for key in ("p_usv", "v_cmd", "m_tet", "d_bd"):
        np.testing.assert_array_equal(again[key], saved[key])

    code, out, _ = run_cli(capsys, "simulate", "s.npz", "--set", "horizon=6", "--json")
    assert code == 0 and json.loads(out)["metrics"] != record["metrics"]


@pytest.mark.slow
def test_rerun_keeps_float64(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario = write(tmp_path, replace("duration = 40.0", "duration = 5.0"))
    code, out, err = run_cli(capsys, "simulate", scenario, "--x64", "--json")
    assert code == 0, err
    first = json.loads(out)
    assert first["dtype"] == "float64"
    assert load_trajectory(tmp_path / "s.npz")["p_usv"].dtype == np.float64
    code, out, err = run_cli(capsys, "simulate", "s.npz", "--json")
    assert code == 0, err
    rerun = json.loads(out)
    assert rerun["dtype"] == "float64" and rerun["metrics"] == first["metrics"]


def test_bad_trajectory_input(tmp_path, capsys):
    not_npz = tmp_path / "x.npz"
    not_npz.write_bytes(b"not a zip file")
    code, _, err = run_cli(capsys, "simulate", not_npz)
    assert code == 2 and err.startswith(f"error: {not_npz}: (file): not a trajectory")
    assert err.count("\n") == 1
    missing = tmp_path / "none.npz"
    code, _, err = run_cli(capsys, "simulate", missing)
    assert code == 2 and err == f"error: {missing}: (file): file not found\n"
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    code, _, err = run_cli(capsys, "simulate", other)
    assert code == 2 and err.startswith(f"error: {other}: scenario: missing")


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
