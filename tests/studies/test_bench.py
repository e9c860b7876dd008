"""Benchmark (``ttavo bench``): the NumPy reference is the same closed loop, the JSON
record has the documented schema, and the flop counter counts what it should.

Timings themselves are not tested (STYLE: benchmarks are scripts, not timed tests).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax import bench
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.core.types import MODE_EMERGENCY, MODE_EVASIVE, MODE_NOMINAL

N_STEPS = 300


@pytest.fixture(scope="module")
def closed_loops():
    """Encounter 0 of the benchmark and the literal paper scenario, float64, 30 s."""
    with jax.enable_x64(True):
        config, params, scenario = bench.encounter_batch(1, jnp.float64)
        paper = bench.paper_simulation(jnp.float64)
        params, scenario = jax.tree.map(
            lambda x, y: jnp.concatenate([x, jnp.asarray(y)[None]]),
            (params, scenario),
            (paper.params, paper.scenario),
        )
        config = windowed(config, params)
        traj, _ = rollout_batch(config, params, scenario, N_STEPS, record=True)
        traj = jax.tree.map(np.asarray, traj)
        params_np = jax.tree.map(np.asarray, params)
        scenario_np = jax.tree.map(np.asarray, scenario)
        refs = [
            bench.numpy_rollout(config, params_np, scenario_np, N_STEPS, i)
            for i in range(2)
        ]
    return traj, refs, params, scenario


def test_numpy_reference_takes_the_same_decisions(closed_loops):
    traj, refs, _, _ = closed_loops
    for i, ref in enumerate(refs):
        np.testing.assert_array_equal(ref["mode"], traj.mode[i])
        np.testing.assert_array_equal(ref["release"], traj.release[i])
        np.testing.assert_allclose(ref["v_cmd"], traj.v_cmd[i], atol=1e-5, rtol=0)
        np.testing.assert_allclose(ref["psi_cmd"], traj.psi_cmd[i], atol=1e-5)
        np.testing.assert_allclose(ref["L_tet"], traj.L_tet[i], atol=1e-6)
        np.testing.assert_allclose(ref["r_disc"], traj.r_disc[i], rtol=1e-6)
        np.testing.assert_allclose(ref["d_bd"], traj.d_bd[i], atol=1e-6)
        np.testing.assert_allclose(ref["m_tet"], traj.m_tet[i], atol=1e-6)
        np.testing.assert_allclose(ref["p_usv"], traj.p_usv[i], atol=1e-6)
    # the benchmark encounter exercises all three modes within the 300 steps
    for mode in (MODE_NOMINAL, MODE_EVASIVE, MODE_EMERGENCY):
        assert np.any(traj.mode[0] == mode)


def test_planner_inputs_rebuild_the_recorded_memory(closed_loops):
    traj, _, params, scenario = closed_loops
    with jax.enable_x64(True):
        obs, memory = bench.planner_inputs(traj, scenario, params)
    np.testing.assert_allclose(memory.tether_length[:, 0], 22.5)
    np.testing.assert_array_equal(memory.tether_length[:, 1:], traj.L_tet[:, :-1])
    np.testing.assert_array_equal(memory.heading_cmd[:, 1:], traj.psi_cmd[:, :-1])
    np.testing.assert_allclose(memory.separation_dir[:, 0], [[-1.0, 0.0]] * 2)
    np.testing.assert_array_equal(obs.usv_position, traj.p_usv)


def test_encounters_are_fixed_and_prefix_stable():
    with jax.enable_x64(True):
        _, _, a = bench.encounter_batch(3, jnp.float64, seed=5)
        _, _, b = bench.encounter_batch(5, jnp.float64, seed=5)
        _, _, c = bench.encounter_batch(3, jnp.float64, seed=6)
    np.testing.assert_array_equal(a.obstacles.position, b.obstacles.position[:3])
    assert not np.allclose(a.obstacles.position, c.obstacles.position)
    assert a.obstacles.position.shape == (3, 3, 3)


def test_count_ops_multiplies_loops():
    def f(x):
        y = jax.lax.fori_loop(0, 5, lambda i, u: u * u + 1.0, x)  # 2 ops × 5
        return jnp.sqrt(y) / 2.0 + jnp.sin(y).sum()

    counts = bench.count_ops(jax.make_jaxpr(f)(jnp.ones(4)))
    # 4 elements: the scan 5 × (mul, add per element + the counter's add), + the add
    assert counts["arith"] == 5 * (2 * 4 + 1) + 4
    assert counts["sqrt"] == 4
    assert counts["div"] == 4
    assert counts["transcendental"] == 4
    assert counts["reduce"] == 4


def test_cli_json_schema(capsys):
    code = bench.cli_main(["--json", "--batches", "1,4", "--steps", "20"])
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    assert record["dtype"] == "float32"
    assert record["cpu_count"] >= 1
    assert isinstance(record["jax_version"], str) and record["device"]
    assert record["numpy_reference_steps_per_s"] > 0
    rows = record["results"]
    assert {(r["what"], r["batch"]) for r in rows} == {
        (w, b) for w in ("planner-step", "rollout") for b in (1, 4)
    }
    for r in rows:
        assert r["dtype"] == "float32"
        assert r["compile_s"] > 0 and r["steps_per_s"] > 0
        assert 0.0 <= r["grid_fraction"] <= 1.0
        assert 1 <= r["capacity"] <= r["batch"]
        assert r["speedup_vs_numpy"] > 0
    for r in rows:
        if r["what"] == "rollout":
            assert r["window_overflow_steps"] == 0
            assert r["steps"] == 20
