"""model = "3dof" end to end: the hard engine, ``ttavo simulate`` and ``ttavo avoid``.

The planners run unchanged on top of the autopilot; the vehicle is checked against
its limits (tests/core/test_usv3dof.py validates the model itself).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.cli.main import main
from ttavo_jax.config.scenario import paper_scenario
from ttavo_jax.core.usv3dof import SPEED_BOUND
from ttavo_jax.sim.build import build
from ttavo_jax.sim.rollout import rollout

GRID = dict(heading_samples=40, speed_samples=5, boundary_samples=36, depth_layers=4)

SCENARIO = """
[scenario]
duration = 40.0
dt = 0.1
current = [0.1, -0.05]
[usv]
position = [0.0, 0.0, 0.0]
model = "3dof"
[hrov]
position = [0.0, 0.0, -15.0]
route = [[0.0, 0.0], [400.0, 0.0]]
speed = 1.2
[[obstacle]]
length = 12.0
beam = 7.0
draft = 2.0
speed = 0.75
heading_deg = 180.0
position = [50.0, 0.0, 0.0]
"""


def test_paper_scenario_rollout_under_3dof():
    """300 steps of the paper scenario with tta-vo: finite, the USV follows the HROV,
    its water-relative speed stays below the bound and near the commands."""
    with jax.enable_x64(True):
        sim = build(paper_scenario().replace(model="3dof"), dtype=jnp.float64)
        assert sim.model == "3dof"
        config = sim.config.replace(**GRID)
        traj, metrics = rollout(config, sim.params, sim.scenario, 300, "3dof")
    p, v = np.asarray(traj.p_usv), np.asarray(traj.v_usv)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
    water = np.linalg.norm(v - np.asarray(sim.scenario.current), axis=-1)
    assert water.max() <= SPEED_BOUND
    assert water.max() <= float(sim.params.speed_max) * 1.1  # autopilot overshoot
    assert np.linalg.norm(p[-1, :2] - p[0, :2]) > 10.0  # it moved along
    assert np.all(p[:, 2] == p[0, 2])


@pytest.mark.slow
def test_simulate_and_avoid_cli_3dof(tmp_path, capsys):
    path = tmp_path / "enc.toml"
    path.write_text(SCENARIO)
    traj = str(tmp_path / "traj.npz")
    args = ["simulate", str(path), "--json", "--set", "heading_samples=40"]
    assert main([*args, "--out", traj]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["model"] == "3dof" and np.isfinite(record["metrics"]["d_bd_min"])
    out = tmp_path / "ref.npz"
    assert main(["avoid", str(path), "--json", "--out", str(out)]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["class"] == "avoidable"
    with np.load(out) as f:
        assert json.loads(str(f["params"]))["model"] == "3dof"
        water = np.linalg.norm(f["v_usv"] - np.array([0.1, -0.05]), axis=-1)
        assert water.max() <= SPEED_BOUND and np.min(f["d_bd"]) > 0
