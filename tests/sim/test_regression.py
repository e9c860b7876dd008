"""Regression: the optimised batch engine decides exactly as the unoptimised step.

The optimised path is ``rollout_batch`` with the heading window sized by
``planner.window_size`` and a compaction capacity (3) smaller than the batch (16), so
the evasive scenarios are gathered over several rounds. The reference path is
``plan_step`` with ``Config()`` (the full 150-heading fan and the full candidate
grid), called on the observation recorded at each step, with the planner memory
rebuilt from the previous recorded step (index rule of docs/files.md). Both in float64.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.core.geometry import wrap
from ttavo_jax.core.types import MODE_EMERGENCY, MODE_EVASIVE, MODE_NOMINAL, Config
from ttavo_jax.planners.tta_vo.planner import plan_step, window_size
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.studies.bench.inputs import encounter_batch, planner_inputs

N_SCENARIOS = 16
N_STEPS = 300
CAPACITY = 3
SEED = 2024


def _engine_and_reference(
    dtype, options: dict, n_scenarios: int = N_SCENARIOS, n_steps: int = N_STEPS
):
    """The batch engine's run and plan_step at every recorded step (module doc)."""
    with jax.enable_x64(dtype == jnp.float64):
        config, params, scenario = encounter_batch(n_scenarios, dtype, SEED)
        config = config.replace(**options)
        fast = windowed(config, params)
        traj, metrics = rollout_batch(
            fast, params, scenario, n_steps, record=True, capacity=CAPACITY
        )
        obs, memory = planner_inputs(traj, scenario, params)
        reference = jax.jit(jax.vmap(functools.partial(plan_step, config)))
        outs = []
        for i in range(n_scenarios):  # one scenario's steps per call
            take = functools.partial(jax.tree.map, lambda x: x[i])  # noqa: B023
            step_params = jax.tree.map(
                lambda x: jnp.broadcast_to(x[i], (n_steps,) + x.shape[1:]),  # noqa: B023
                params,
            )
            dt = jnp.broadcast_to(scenario.dt[i], (n_steps,))
            out, _ = reference(step_params, take(obs), take(memory), dt)
            outs.append(jax.tree.map(np.asarray, out))
        ref = jax.tree.map(lambda *x: np.stack(x), *outs)
    return config, fast, params, jax.tree.map(np.asarray, traj), metrics, ref


# 16 encounters × 300 steps in two rounds: ~35 s of CPU with its compilations, so every
# test on it is marked slow, as the variants are (CI runs them all; run this file
# after a change to the engine).
@pytest.fixture(scope="module")
def runs():
    return _engine_and_reference(jnp.float64, {})


# The engine's other paths: float32 (as sweeps run) with the VO screen, and the options
# that turn the screen off (max-clearance needs clearance values) or widen the window.
VARIANTS = {
    "float32-paper": (jnp.float32, {}),
    "float64-max-clearance-both-soft": (
        jnp.float64,
        dict(emergency="max-clearance", heading_side="both", tether_constraint="soft"),
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_engine_variants_decide_as_plan_step(variant):
    dtype, options = VARIANTS[variant]
    _, _, _, traj, _, ref = _engine_and_reference(dtype, options, 6, 150)
    assert np.any(traj.mode == MODE_EVASIVE) and np.any(traj.mode == MODE_EMERGENCY)
    np.testing.assert_array_equal(traj.mode, ref.mode)
    np.testing.assert_array_equal(traj.u_cmd, ref.speed_cmd)
    np.testing.assert_array_equal(traj.psi_cmd, ref.heading_cmd)
    np.testing.assert_array_equal(traj.L_tet, ref.tether_length)


@pytest.mark.slow
def test_setup_is_the_optimised_path(runs):
    config, fast, params, traj, metrics, _ = runs
    assert config == Config()  # paper defaults
    assert fast.window_headings == window_size(params) < config.heading_samples
    assert CAPACITY < N_SCENARIOS
    # the set exercises every mode and the release rule
    modes = traj.mode
    for mode in (MODE_NOMINAL, MODE_EVASIVE, MODE_EMERGENCY):
        assert np.any(modes == mode)
    assert np.any(traj.release)
    # steps where more scenarios than the capacity needed the grid: several rounds
    assert np.max(np.sum(modes != MODE_NOMINAL, axis=0)) > CAPACITY


@pytest.mark.slow
def test_window_never_overflows(runs):
    *_, metrics, _ = runs
    np.testing.assert_array_equal(np.asarray(metrics.window_overflow_steps), 0)


@pytest.mark.slow
def test_decisions_identical_to_full_grid_plan_step(runs):
    *_, traj, _, ref = runs
    np.testing.assert_array_equal(traj.mode, ref.mode)
    np.testing.assert_array_equal(traj.release, ref.release)
    np.testing.assert_array_equal(traj.u_cmd, ref.speed_cmd)
    np.testing.assert_array_equal(traj.psi_cmd, ref.heading_cmd)
    np.testing.assert_array_equal(traj.L_tet, ref.tether_length)
    np.testing.assert_allclose(traj.r_disc, ref.r_disc, rtol=1e-5, atol=0)
    np.testing.assert_array_equal(traj.v_nom, ref.velocity_nom)
    np.testing.assert_array_equal(traj.in_risk, ref.in_risk)


@pytest.mark.slow
def test_reference_forbidden_mask_agrees_on_the_window(runs):
    """Where v_nom was forbidden, the chosen candidate is outside V_forb of the full
    grid, and every admissible candidate lies inside the evaluated window."""
    _, fast, _, traj, _, ref = runs
    evasive = traj.mode == MODE_EVASIVE
    assert np.any(evasive)
    forbidden = ref.forbidden[evasive]  # (S, n_headings, n_speeds)
    v = traj.v_cmd[evasive]
    nom = np.arctan2(traj.v_nom[evasive, 1], traj.v_nom[evasive, 0])
    heading = np.arctan2(v[:, 1], v[:, 0])
    step = np.deg2rad(0.5)
    j = np.rint(np.asarray(wrap(nom - heading)) / step).astype(int)
    speeds = np.linspace(0.1, 1.3, 13)
    k = np.argmin(np.abs(np.linalg.norm(v, axis=1)[:, None] - speeds), axis=1)
    assert np.all((0 <= j) & (j < fast.heading_samples))
    assert not np.any(forbidden[np.arange(j.size), j, k])
