"""The host adapter (planners.host): NumPy planners behind ``jax.pure_callback``.

* The NumPy TTA-VO baseline through the adapter
  (``studies.bench.numpy_planner:NUMPY_TTA_VO``) gives the built-in tta-vo's results on
  the smoke sweep's tta-vo runs (both points × 8 scenarios, 200 steps, float32): the
  same ``safe`` column, the metrics within :data:`METRIC_ATOL`.
* examples/numpy_planner.py follows examples/my_planner.py's trajectory.
* A host step that raises, or returns the wrong shape, makes its runs invalid
  (``planner_error_step`` ≥ 0, not safe) and the rollout goes on.
"""

from __future__ import annotations

import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax import cli, load_scenario
from ttavo_jax.config.sweep import load_sweep
from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.sim.rollout import rollout, rollout_batch, windowed
from ttavo_jax.studies.bench.inputs import encounter_batch
from ttavo_jax.studies.bench.numpy_planner import REFERENCE, configure
from ttavo_jax.studies.sweep.engine import generate_scenarios

ROOT = Path(__file__).resolve().parents[2]
# m; float32 runs: measured max |Δ| 0 (d_bd_min) and 1.9e-6 m (m_tet_min)
METRIC_ATOL = 1e-4
# Not comparable: the host step reports no diagnostics, so its runs record mode 0.
NOT_REPORTED = ("emergency_steps",)


def smoke_tta_vo_runs():
    """(config, params (B,), scenarios (B,)) of the smoke sweep's tta-vo points."""
    sweep = load_sweep(ROOT / "sweeps" / "smoke.toml")
    scenarios, _ = generate_scenarios(sweep)
    points = [p for p in sweep.points if p.setting["planner"] == "tta-vo"]
    assert len(points) == 2 and len({p.config() for p in points}) == 1
    n = sweep.scenarios
    dtype = np.dtype(sweep.dtype)
    rows = [jax.tree.map(lambda x: np.full(n, x), p.params(dtype)) for p in points]
    params = jax.tree.map(lambda *x: np.concatenate(x), *rows)
    scenarios = jax.tree.map(lambda x: np.concatenate([x] * len(points)), scenarios)
    return points[0].config(), params, scenarios, round(sweep.duration / sweep.dt)


@pytest.mark.slow
def test_numpy_tta_vo_gives_the_builtin_results_on_the_smoke_sweep():
    config, params, scenarios, n_steps = smoke_tta_vo_runs()
    got = {}
    for ref in ("tta-vo", REFERENCE):
        _, m = rollout_batch(config.replace(planner=ref), params, scenarios, n_steps)
        got[ref] = jax.tree.map(np.asarray, run_metrics_dict(m))
    want, host = got["tta-vo"], got[REFERENCE]
    assert want["safe"].shape == (16,)
    np.testing.assert_array_equal(host["safe"], want["safe"])
    for name in set(want) - {"safe", *NOT_REPORTED}:
        np.testing.assert_allclose(
            host[name], want[name], rtol=0, atol=METRIC_ATOL, err_msg=name
        )


@pytest.mark.slow
def test_numpy_tta_vo_in_float64_gives_the_builtin_results():
    """float64, the benchmark encounters (64 × 100 steps): equal to round-off.

    (It does not reproduce the condition host._callback guards against: a callback
    run on a thread without the x64 context, seen once at 64 × 300 steps.)"""
    with jax.enable_x64(True):
        config, params, scenarios = encounter_batch(64, jnp.float64)
        got = {}
        for ref in ("tta-vo", REFERENCE):
            cfg = windowed(config.replace(planner=ref), params)
            _, m = rollout_batch(cfg, params, scenarios, 100)
            got[ref] = jax.tree.map(np.asarray, run_metrics_dict(m))
    want, host = got["tta-vo"], got[REFERENCE]
    np.testing.assert_array_equal(host["safe"], want["safe"])
    for name in set(want) - {"safe", *NOT_REPORTED}:
        assert host[name].dtype == want[name].dtype, name
        np.testing.assert_allclose(host[name], want[name], rtol=0, atol=1e-9)


def test_refuses_the_extensions():
    with pytest.raises(ValueError, match="emergency"):
        configure(
            load_scenario("builtin:paper").config.replace(emergency="max-clearance")
        )


def test_numpy_example_follows_the_jax_example():
    runs = {}
    for name in ("my_planner", "numpy_planner"):
        ref = f"{ROOT / 'examples' / name}.py:PLANNER"
        sim = load_scenario("builtin:paper", planner=ref)
        runs[name], _ = rollout(sim.config, sim.params, sim.scenario, 150)
    jax_run, host_run = runs["my_planner"], runs["numpy_planner"]
    assert np.all(host_run.command_finite)
    for name in ("p_usv", "u_cmd", "L_tet", "d_bd", "m_tet"):
        np.testing.assert_allclose(
            getattr(host_run, name), getattr(jax_run, name), rtol=0, atol=1e-3,
            err_msg=name,
        )  # fmt: skip
    np.testing.assert_allclose(
        np.cos(host_run.psi_cmd - jax_run.psi_cmd), 1.0, rtol=0, atol=1e-6
    )


BAD_PLANNERS = """
import numpy as np
from ttavo_jax import host_planner

def raising(params, obs, state, dt):
    if np.any(state["k"] >= 4):  # fails from step 4 on
        raise RuntimeError("solver diverged")
    speed, heading = np.full_like(dt, 0.8), np.zeros_like(dt)
    return speed, heading, obs.tether_length, {"k": state["k"] + 1}

def wrong_shape(params, obs, state, dt):
    return np.ones((dt.shape[0], 2)), np.zeros_like(dt), obs.tether_length, state

def wrong_state(params, obs, state, dt):
    return np.ones_like(dt), np.zeros_like(dt), obs.tether_length, {"n": np.ones(3)}

RAISING = host_planner("raising", raising, state={"k": ((), None)})
WRONG_SHAPE = host_planner("wrong-shape", wrong_shape)
WRONG_STATE = host_planner("wrong-state", wrong_state, state={"n": ((2,), None)})
"""


@pytest.mark.parametrize(
    "name, first_bad", [("RAISING", 4), ("WRONG_SHAPE", 0), ("WRONG_STATE", 0)]
)
def test_failing_host_step_makes_invalid_runs(tmp_path, capfd, name, first_bad):
    (tmp_path / "bad.py").write_text(BAD_PLANNERS)
    sim = load_scenario("builtin:paper", planner=f"{tmp_path / 'bad.py'}:{name}")
    batch = jax.tree.map(lambda x: np.stack([np.asarray(x)] * 2), sim.params)
    scenarios = jax.tree.map(lambda x: np.stack([np.asarray(x)] * 2), sim.scenario)
    traj, m = rollout_batch(sim.config, batch, scenarios, 12, record=True)
    np.testing.assert_array_equal(m.planner_error_step, [first_bad] * 2)
    assert not np.any(m.safe)
    finite = np.asarray(traj.command_finite)
    assert np.all(finite[:, :first_bad]) and not np.any(finite[:, first_bad:])
    assert np.all(np.isfinite(traj.p_usv))  # stopped, not NaN: the rollout went on
    assert "warning: planner" in capfd.readouterr().err


@pytest.mark.slow
def test_ttavo_sweep_with_the_numpy_tta_vo_in_the_sweep_file(tmp_path, capsys):
    """``planner = "…numpy_planner:NUMPY_TTA_VO"`` in a sweep file, ``ttavo sweep``."""
    sweep = ROOT / "tests" / "planners" / "numpy_tta_vo_sweep.toml"
    out = tmp_path / "out"
    assert cli.main(["sweep", str(sweep), "--out", str(out), "--no-progress"]) == 0
    assert "2 point(s) × 2 scenario(s)" in capsys.readouterr().out
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["planner"] for r in rows} == {REFERENCE}
    assert {r["safe"] for r in rows} <= {"0", "1"}
    assert (out / "report.md").is_file()
