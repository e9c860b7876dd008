"""The closed-loop step skeleton (core.loop), shared by the hard and the soft rollout.

* Batched (the planner sees the whole batch, as the hard engine's compaction needs)
  equals the per-scenario step mapped over the batch, bit for bit.
* What it does, written out: t = kΔt, the observation is the USV state and the true
  obstacles at t plus the step's noise (the same draw for the same k), the metrics use
  the tether-aware radius for every variant, the USV moves by ``usv_step`` of the
  plan's command.

The soft planner step is the plan here (its plan has every field the skeleton reads);
the hard one is exercised through ``sim.rollout`` (tests/sim).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.config.scenario import paper_scenario
from ttavo_jax.core.envelope import tether_radius
from ttavo_jax.core.loop import closed_loop_step, initial_state, observe
from ttavo_jax.core.vehicles import usv_step
from ttavo_jax.planners.tta_vo.planner import window_size
from ttavo_jax.planners.tta_vo.soft import Temperatures, soft_plan_step
from ttavo_jax.sim.build import build

GRID = dict(heading_samples=40, speed_samples=5, boundary_samples=36, depth_layers=4)
N_SCENARIOS = 3
K = 37


@pytest.fixture(scope="module")
def batch():
    """The paper scenario, vessels shifted by i·(−4, 3) m in scenario i, with noise."""
    with jax.enable_x64(True):
        sim = build(paper_scenario(), dtype=jnp.float64)
        stack = functools.partial(
            jax.tree.map, lambda x: jnp.stack([jnp.asarray(x)] * N_SCENARIOS)
        )
        params, scenario = stack(sim.params), stack(sim.scenario)
        shift = jnp.arange(N_SCENARIOS)[:, None, None] * jnp.asarray([-4.0, 3.0, 0.0])
        obstacles = dataclasses.replace(
            scenario.obstacles, position=scenario.obstacles.position + shift
        )
        noise = jnp.broadcast_to(jnp.asarray([0.3, 0.05]), (N_SCENARIOS, 2))
        scenario = dataclasses.replace(
            scenario, obstacles=obstacles, obstacle_noise=noise
        )
        config = sim.config.replace(window_headings=window_size(params), **GRID)
        yield config, params, scenario


def _steps(config, params, scenario):
    """(per-scenario step vmapped, batched step) at step K, from the initial state."""
    temps = Temperatures.create(jnp.float64)
    usv, memory = jax.vmap(initial_state)(params, scenario)
    k = jnp.asarray(K, jnp.int32)

    def one(p, s, u, m):
        def plan(obs, mem):
            return soft_plan_step(config, p, temps, obs, mem, s.dt)

        return closed_loop_step(plan, config, p, s, u, m, k, "kinematic")

    plan_b = jax.vmap(functools.partial(soft_plan_step, config), (0, None, 0, 0, 0))

    def whole():
        def plan(obs, mem):
            return plan_b(params, temps, obs, mem, scenario.dt)

        return closed_loop_step(
            plan, config, params, scenario, usv, memory, k, "kinematic", batched=True
        )

    each = jax.jit(jax.vmap(one))(params, scenario, usv, memory)
    return usv, memory, each, jax.jit(whole)()


@pytest.mark.parametrize("planner", ["tta-vo", "basic-vo"])
def test_batched_step_equals_per_scenario_step(batch, planner):
    config, params, scenario = batch
    with jax.enable_x64(True):
        usv, memory, each, whole = _steps(
            config.replace(planner=planner), params, scenario
        )
        for a, b in zip(jax.tree.leaves(each), jax.tree.leaves(whole), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

        t = K * np.asarray(scenario.dt)
        np.testing.assert_array_equal(np.asarray(each.t), t)
        np.testing.assert_array_equal(each.obs.usv_position, usv.position)
        np.testing.assert_array_equal(each.obs.usv_velocity, usv.velocity)
        true = scenario.obstacles
        want_xy = np.asarray(true.position[..., :2]) + t[:, None, None] * np.asarray(
            true.velocity
        )
        np.testing.assert_allclose(
            each.true_obs.position[..., :2], want_xy, rtol=0, atol=1e-12
        )
        # The planner sees the noisy obstacles: x, y and velocity perturbed, z not;
        # the same k gives the same draw.
        seen = each.obs.obstacles
        assert np.all(
            np.asarray(seen.position[..., :2] != each.true_obs.position[..., :2])
        )
        np.testing.assert_array_equal(
            seen.position[..., 2], each.true_obs.position[..., 2]
        )
        again, _ = jax.vmap(observe, (0, 0, 0, None))(
            scenario, usv, jnp.asarray(t), jnp.asarray(K, jnp.int32)
        )
        np.testing.assert_array_equal(again.obstacles.position, seen.position)
        np.testing.assert_array_equal(again.obstacles.velocity, seen.velocity)

        # The metrics' radius: the plan's r_disc, except basic-vo (tether-aware).
        if planner == "basic-vo":
            radius = jax.vmap(functools.partial(tether_radius, config))
            want_r = radius(params, each.obs, memory.tether_length)
            assert not np.allclose(each.plan.r_disc, want_r)
        else:
            want_r = each.plan.r_disc
        np.testing.assert_array_equal(each.r_tether, want_r)

        plan = each.plan
        move = jax.vmap(functools.partial(usv_step, "kinematic"))
        want_usv = move(usv, plan.speed_cmd, plan.heading_cmd, scenario)
        for a, b in zip(
            jax.tree.leaves(each.usv), jax.tree.leaves(want_usv), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(
            each.metrics.m_tet, plan.tether_length - plan.distance_3d
        )
