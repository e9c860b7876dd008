"""The closed-loop step skeleton (core.loop), shared by every planner.

* Batched (the planner sees the whole batch, as the hard engine's compaction needs)
  equals the per-scenario step mapped over the batch, bit for bit.
* What it does, written out: t = kΔt, the observation is the USV state and the true
  obstacles at t plus the step's noise (the same draw for the same k), the metrics use
  the tether-aware radius from the simulator's own tether length for every planner,
  the USV moves by ``usv_step`` of the enforced command.

The plan here is the soft planner step wrapped as a Command; the hard planners are
exercised through ``sim.rollout`` (tests/sim) and the contract suite (tests/planners).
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
from ttavo_jax.core.loop import (
    closed_loop_step,
    enforce,
    initial_usv,
    observe,
    tether_limits,
    truth,
)
from ttavo_jax.core.types import Command, PlannerMemory
from ttavo_jax.core.vehicles import first_route_direction, usv_step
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


def _as_command(plan):
    return Command(plan.speed_cmd, plan.heading_cmd, plan.tether_length, None)


def _steps(config, params, scenario):
    """(per-scenario step vmapped, batched step) at step K, from the initial state."""
    temps = Temperatures.create(jnp.float64)
    usv = jax.vmap(initial_usv)(scenario)
    memory = jax.vmap(PlannerMemory.initial)(
        params, jax.vmap(first_route_direction)(scenario)
    )
    # A tether longer than L0, so that the metrics' radius is not the planner's.
    tether = params.tether_length_nominal + 3.0
    k = jnp.asarray(K, jnp.int32)

    def one(p, s, u, length, m):
        def plan(obs, mem):
            out, nxt = soft_plan_step(config, p, temps, obs, mem, s.dt)
            return _as_command(out), nxt

        return closed_loop_step(plan, config, p, s, u, length, m, k, "kinematic")

    plan_b = jax.vmap(functools.partial(soft_plan_step, config), (0, None, 0, 0, 0))

    def whole():
        def plan(obs, mem):
            out, nxt = plan_b(params, temps, obs, mem, scenario.dt)
            return _as_command(out), nxt

        return closed_loop_step(
            plan,
            config,
            params,
            scenario,
            usv,
            tether,
            memory,
            k,
            "kinematic",
            batched=True,
        )

    each = jax.jit(jax.vmap(one))(params, scenario, usv, tether, memory)
    return usv, tether, each, jax.jit(whole)()


# tta-vo's ~20 s (its engine compiles twice) is marked slow; basic-vo stays quick.
@pytest.mark.parametrize(
    "planner", [pytest.param("tta-vo", marks=pytest.mark.slow), "basic-vo"]
)
def test_batched_step_equals_per_scenario_step(batch, planner):
    config, params, scenario = batch
    with jax.enable_x64(True):
        usv, tether, each, whole = _steps(
            config.replace(planner=planner), params, scenario
        )
        for a, b in zip(jax.tree.leaves(each), jax.tree.leaves(whole), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

        t = K * np.asarray(scenario.dt)
        np.testing.assert_array_equal(np.asarray(each.t), t)
        np.testing.assert_array_equal(each.obs.usv_position, usv.position)
        np.testing.assert_array_equal(each.obs.usv_velocity, usv.velocity)
        np.testing.assert_array_equal(each.obs.tether_length, tether)
        np.testing.assert_array_equal(each.obs.route, scenario.route)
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

        # The metrics' radius: tether-aware from the simulator's L on the true
        # state, for every planner (never the plan's r_disc).
        radius = jax.vmap(functools.partial(tether_radius, config))
        want_r = radius(params, jax.vmap(truth)(each.obs, each.true_obs), tether)
        np.testing.assert_array_equal(each.r_tether, want_r)
        r_safe = np.asarray(params.usv_safety_radius)[:, None]
        assert np.all(np.asarray(each.r_tether) >= r_safe)

        done = each.enforced
        move = jax.vmap(functools.partial(usv_step, "kinematic"))
        want_usv = move(usv, done.speed, done.heading, scenario)
        for a, b in zip(
            jax.tree.leaves(each.usv), jax.tree.leaves(want_usv), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        d3 = np.linalg.norm(
            np.asarray(each.obs.usv_position) - np.asarray(each.obs.hrov_position),
            axis=-1,
        )
        np.testing.assert_allclose(
            each.metrics.m_tet, np.asarray(done.tether_length) - d3, atol=1e-12
        )


def test_enforce_clips_counts_and_passes_commands_within_limits():
    """Within the limits a command passes bit for bit; outside, it is clipped to the
    speed and tether limits and flagged; a non-finite command stops the USV."""
    with jax.enable_x64(True):
        sim = build(paper_scenario(), dtype=jnp.float64)
        p, dt = sim.params, sim.scenario.dt
        prev = jnp.asarray(30.0)
        low, high = tether_limits(p, prev, dt)
        np.testing.assert_allclose([low, high], [30.0 - 0.02, 30.0 + 0.035])
        ok = enforce(p, Command(jnp.asarray(1.0), jnp.asarray(0.3), high), 0.0, prev, dt)
        assert not bool(ok.violation) and bool(ok.finite)
        assert float(ok.speed) == 1.0 and float(ok.tether_length) == float(high)
        cases = [
            (5.0, 0.3, 30.0, 1.3, 30.0),  # too fast
            (-1.0, 0.3, 30.0, 0.0, 30.0),  # backwards
            (1.0, 0.3, 31.0, 1.0, 30.035),  # paid out faster than L̇_rel
            (1.0, 0.3, 10.0, 1.0, 29.98),  # reeled in faster than L̇_rec
        ]
        for speed, heading, length, want_u, want_l in cases:
            cmd = Command(jnp.asarray(speed), jnp.asarray(heading), jnp.asarray(length))
            out = enforce(p, cmd, 0.0, prev, dt)
            assert bool(out.violation) and bool(out.finite)
            assert float(out.speed) <= 1.3 * (1 + 1e-5)
            np.testing.assert_allclose(
                [float(out.speed), float(out.tether_length)], [want_u, want_l]
            )
        bad = Command(jnp.asarray(jnp.nan), jnp.asarray(0.3), jnp.asarray(30.0))
        out = enforce(p, bad, 0.7, prev, dt)
        assert not bool(out.finite)
        assert float(out.speed) == 0.0 and float(out.heading) == 0.7
        assert float(out.tether_length) == 30.0
        wrapped = enforce(p, Command(jnp.asarray(1.0), jnp.asarray(7.0), prev), 0, prev, dt)
        np.testing.assert_allclose(float(wrapped.heading), 7.0 - 2 * np.pi)
