"""The rh-search planner (planners/rh_search/search.py, docs/rh_search.md).

* Limits on random states: speed ≤ speed_max, the tether command within the release
  and recovery rates over Δt and ≤ L_max (≥ L0 once L_prev ≥ L0), with and without a
  re-plan at the step.
* It never reads the true future: its plan_fn receives only the Observation and its
  memory; two scenarios whose HROV routes differ only after a later waypoint (same
  observations until the HROV reaches it) give the same commands bit for bit.
* The tether schedule of a maneuver keeps the rates and reaches d_UH + slack.
* A two-phase maneuver's predicted path converges on its first, then its second
  target, within the speed limit; the refinement perturbs the best maneuvers
  deterministically; a re-plan finds a safe maneuver around a parked vessel.
* The current estimate comes from the observed ground velocity and the last command
  (zero when they agree, bounded), and the prediction compensates it.
* Safe in the paper scenario (slow).
* The tuner refuses it (``params.planner``).
"""

from __future__ import annotations

import dataclasses
import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_state, random_states

from ttavo_jax.config.scenario import paper_scenario
from ttavo_jax.core.types import Config, Observation, Params
from ttavo_jax.planners.rh_search import search as rh_search
from ttavo_jax.planners.rh_search.search import (
    RhMemory,
    rh_batch_planner,
    rh_plan,
    tether_plan,
)
from ttavo_jax.sim.build import build
from ttavo_jax.sim.rollout import rollout

CONFIG = Config(planner="rh-search", boundary_samples=36, depth_layers=4)
DT = 0.1


def _memory(state, rng, n, replan: bool) -> RhMemory:
    _, base = make_state(state)
    return RhMemory(
        tether_length=base.tether_length,
        heading_cmd=base.heading_cmd,
        separation_dir=base.separation_dir,
        offset=jnp.asarray(rng.uniform(-40, 40, (n, 2))),
        anchor=jnp.asarray(rng.uniform(-20, 20, (n, 2))),
        anchored=jnp.asarray((rng.random(n) < 0.3).astype(float)),
        offset2=jnp.asarray(rng.uniform(-40, 40, (n, 2))),
        switch_in=jnp.asarray(
            np.where(rng.random(n) < 0.5, rh_search.NEVER, rng.uniform(-5, 40, n))
        ),
        velocity_cmd=jnp.asarray(rng.uniform(-1, 1, (n, 2))),
        current=jnp.asarray(rng.uniform(-0.3, 0.3, (n, 2))),
        since_replan=jnp.full(n, 5.0 if replan else 0.2),
    )


@pytest.mark.slow
@pytest.mark.parametrize("replan", [True, False])
def test_limits_on_random_states(rng, replan):
    n = 64
    state = random_states(rng, n)
    state["tether_length"] = np.where(
        rng.random(n) < 0.5, state["tether_length"], rng.uniform(22.5, 100.0, n)
    )
    obs, _ = make_state(state)
    memory = _memory(state, rng, n, replan)
    params = Params.create(jnp.float64)
    step = jax.jit(jax.vmap(lambda o, m: rh_plan(CONFIG, params, o, m, DT)))
    plan, nxt = step(obs, memory)
    prev = np.asarray(memory.tether_length)
    length = np.asarray(plan.tether_length)
    eps = 1e-9
    assert np.all(np.asarray(plan.speed_cmd) <= float(params.speed_max) + eps)
    assert np.allclose(np.linalg.norm(plan.velocity_cmd, axis=-1), plan.speed_cmd)
    assert np.all(length - prev <= float(params.release_rate) * DT + eps)
    assert np.all(prev - length <= float(params.recovery_rate) * DT + eps)
    assert np.all(length <= float(params.tether_length_max) + eps)
    above = prev >= float(params.tether_length_nominal)
    assert np.all(length[above] >= float(params.tether_length_nominal) - eps)
    np.testing.assert_array_equal(nxt.tether_length, plan.tether_length)
    since = np.asarray(nxt.since_replan)
    np.testing.assert_allclose(since, DT if replan else 0.2 + DT)
    if not replan:  # the maneuver's clock runs on between re-plans
        np.testing.assert_allclose(nxt.switch_in, np.asarray(memory.switch_in) - DT)


def test_tether_plan_rates_and_reach():
    params = Params.create(jnp.float64)
    h = float(params.rh_horizon) / (rh_search.RH_SAMPLES - 1)
    d3 = 25.0 + 8.0 * np.sin(np.linspace(0, 2, rh_search.RH_SAMPLES))  # slope < L̇_rel·h
    length = np.asarray(tether_plan(params, jnp.asarray(30.0), jnp.asarray(d3), DT))
    steps = np.diff(length)
    assert abs(length[0] - 30.0) <= float(params.release_rate) * DT + 1e-12
    assert np.all(steps <= float(params.release_rate) * h + 1e-9)
    assert np.all(-steps <= float(params.recovery_rate) * h + 1e-9)
    # Reachable requirements are met.
    late = slice(10, None)
    assert np.all(length[late] >= d3[late] + rh_search.TETHER_SLACK - 1e-9)


def test_plan_fn_sees_only_the_observation():
    # By construction: the batched plan_fn and the kernel take no scenario argument.
    plan_fn = rh_batch_planner(CONFIG, Params.create(), jnp.ones(1) * DT)
    assert list(inspect.signature(plan_fn).parameters) == ["obs", "memory"]
    assert "scenario" not in inspect.signature(rh_plan).parameters
    assert inspect.signature(rh_plan).parameters["obs"].annotation in (
        Observation,
        "Observation",
    )


@pytest.mark.slow
def test_future_route_change_does_not_change_the_plan():
    """Same observations until the HROV reaches waypoint 2 → same commands."""
    sim = build(paper_scenario(planner="rh-search"), dtype=jnp.float32)
    dtype = sim.scenario.route.dtype

    def with_route(points):
        route = jnp.asarray(points, dtype)
        return dataclasses.replace(
            sim.scenario, route=route, route_count=jnp.asarray(3, jnp.int32)
        )

    scenario = with_route([[0.0, 0.0], [30.0, 0.0], [30.0, 50.0]])
    other = with_route([[0.0, 0.0], [30.0, 0.0], [60.0, -40.0]])
    reach = 30.0 / float(sim.scenario.hrov_speed)
    n_steps = min(60, int(reach / float(sim.scenario.dt)) - 1)
    config = CONFIG.replace(boundary_samples=sim.config.boundary_samples)
    a, _ = rollout(config, sim.params, scenario, n_steps)
    b, _ = rollout(config, sim.params, other, n_steps)
    np.testing.assert_array_equal(a.p_hrov, b.p_hrov)
    np.testing.assert_array_equal(a.psi_cmd, b.psi_cmd)
    np.testing.assert_array_equal(a.v_cmd, b.v_cmd)
    np.testing.assert_array_equal(a.L_tet, b.L_tet)


@pytest.mark.slow
def test_safe_in_the_paper_scenario():
    sim = build(paper_scenario(planner="rh-search"), dtype=jnp.float32)
    assert sim.config.planner == "rh-search"
    _, metrics = rollout(
        sim.config, sim.params, sim.scenario, sim.n_steps, record=False
    )
    assert bool(metrics.safe)
    assert float(metrics.m_tet_min) > 0 and float(jnp.min(metrics.d_bd_min)) > 0


def test_tuner_refuses_rh_search():
    """The tuner differentiates the soft TTA-VO; rh-search has no relaxation."""
    from ttavo_jax.config.kit import ConfigError
    from ttavo_jax.config.tune import parse_tune

    with pytest.raises(ConfigError) as info:
        parse_tune({"params": {"planner": "rh-search"}}, "t.toml")
    assert info.value.key == "params.planner"
    assert "rh-search" in info.value.message


def _obs_straight(dtype=jnp.float64):
    """One scenario's observation: HROV at the origin heading +x at 1 m/s, no vessel."""
    state = random_states(np.random.default_rng(0), 1)
    obs, _ = make_state(state)
    obs = jax.tree.map(lambda x: x[0], obs)
    return dataclasses.replace(
        obs,
        usv_position=jnp.asarray([0.0, 0.0, 0.0], dtype),
        hrov_position=jnp.asarray([0.0, 0.0, -15.0], dtype),
        hrov_velocity=jnp.asarray([1.0, 0.0], dtype),
        route_direction=jnp.asarray([1.0, 0.0], dtype),
    )


def _maneuver(offset, offset2, switch, anchored=0.0):
    a = jnp.asarray
    return rh_search.Maneuvers(
        a(offset, float), a([0.0, 0.0]), a(anchored), a(offset2, float), a(switch)
    )


def test_two_phase_maneuver_switches_its_target():
    """Before the switch the path converges on HROV + offset, after it on offset2."""
    params = Params.create(jnp.float64).replace(rh_horizon=jnp.asarray(90.0))
    obs = _obs_straight()
    m = _maneuver([0.0, 10.0], [0.0, -10.0], 40.0)
    t, usv, hrov = rh_search.predict_path(params, obs, m)
    rel = np.asarray(usv - hrov)
    t = np.asarray(t)
    first, second = rel[(t > 30) & (t < 40)], rel[t > 75]
    assert len(first) and len(second)
    np.testing.assert_allclose(
        first, np.broadcast_to([0.0, 10.0], first.shape), atol=0.5
    )
    np.testing.assert_allclose(
        second, np.broadcast_to([0.0, -10.0], second.shape), atol=0.5
    )
    one = _maneuver([0.0, 10.0], [0.0, -10.0], rh_search.NEVER)
    _, usv1, _ = rh_search.predict_path(params, obs, one)
    rel1 = np.asarray(usv1 - hrov)[t > 30]
    np.testing.assert_allclose(rel1, np.broadcast_to([0.0, 10.0], rel1.shape), atol=0.5)
    # Speed limit along the prediction.
    speed = np.linalg.norm(np.diff(np.asarray(usv), axis=0), axis=-1) / (t[1] - t[0])
    assert np.all(speed <= float(params.speed_max) + 1e-9)


def test_refinement_perturbs_the_best_and_is_deterministic():
    from ttavo_jax.planners.rh_search import refine as rh_refine

    params = Params.create(jnp.float64)
    obs = _obs_straight()
    memory = RhMemory.initial(params, jnp.asarray([1.0, 0.0]))
    pool = rh_search.candidates(obs, memory)
    c = pool.offset.shape[0]
    order = -jnp.arange(c, dtype=float)  # the first E are the best
    draws = rh_refine.design(jnp.float64)
    hrov = obs.hrov_position[:2]
    new = rh_refine.perturb(pool, order, 0, hrov, params.rh_horizon, draws)
    again = rh_refine.perturb(pool, order, 0, hrov, params.rh_horizon, draws)
    e, s = rh_refine.REFINE_ELITES, rh_refine.REFINE_SAMPLES
    assert new.offset.shape == (e * s, 2)
    jax.tree.map(np.testing.assert_array_equal, new, again)
    switch = np.asarray(new.switch).reshape(e, s)
    assert np.all(switch[:, 0] == rh_refine.NEVER)  # one one-phase sample per elite
    assert np.all((switch[:, 1:] > 0) & (switch[:, 1:] < float(params.rh_horizon)))
    # Perturbations stay near their elite (a few σ).
    base = np.asarray(pool.offset[:e])[:, None]
    near = np.linalg.norm(np.asarray(new.offset).reshape(e, s, 2) - base, axis=-1)
    assert np.all(near < 5 * rh_refine.REFINE_STEP_M[0])


@pytest.mark.slow
def test_replan_picks_a_safe_maneuver_when_one_exists():
    """A vessel parked on the HROV's track: tracking it is unsafe, the plan is not."""
    params = Params.create(jnp.float64)
    obs = _obs_straight()
    obstacles = jax.tree.map(lambda x: x, obs.obstacles)
    n = obstacles.active.shape[0]
    position = np.zeros((n, 3))
    position[0, :2] = [40.0, 0.0]
    obstacles = dataclasses.replace(
        obstacles,
        position=jnp.asarray(position),
        velocity=jnp.zeros((n, 2)),
        heading=jnp.zeros(n),
        length=jnp.full(n, 10.0),
        beam=jnp.full(n, 3.0),
        draft=jnp.full(n, 1.0),
        active=jnp.arange(n) == 0,
    )
    obs = dataclasses.replace(obs, obstacles=obstacles)
    memory = RhMemory.initial(params, jnp.asarray([1.0, 0.0]))
    chosen, best, _ = rh_search.choose(CONFIG, params, obs, memory, DT)
    track = _maneuver([0.0, 0.0], [0.0, 0.0], rh_search.NEVER)
    pair = jax.tree.map(
        lambda a, b: jnp.stack([a, b]), track, rh_search.maneuver_of(chosen)
    )
    (m_track, m_best), _ = rh_search.score_pool(
        CONFIG, params, obs, memory, pair, DT, rh_search.predict_score
    )
    assert float(m_track) < 0 < float(m_best)
    # The chosen one ties with the best (capped margins within the tolerance).
    cap = float(params.rh_margin_cap)
    assert float(m_best) >= min(float(best), cap) - rh_search.MARGIN_TOL - 1e-9


def test_current_estimate_from_the_observed_velocity():
    """Ground velocity − last command → the current (filtered, bounded); none → 0."""
    params = Params.create(jnp.float64)
    obs = _obs_straight()
    memory = RhMemory.initial(params, jnp.asarray([1.0, 0.0]))
    command = jnp.asarray([0.8, -0.3])
    memory = dataclasses.replace(memory, velocity_cmd=command)
    still = rh_search.estimate_current(
        dataclasses.replace(obs, usv_velocity=command), memory, DT
    )
    np.testing.assert_array_equal(still.current, 0.0)
    current = jnp.asarray([0.2, 0.1])
    seen = dataclasses.replace(obs, usv_velocity=command + current)
    for _ in range(int(10 * rh_search.CURRENT_TIME_S / DT)):
        memory = rh_search.estimate_current(seen, memory, DT)
    np.testing.assert_allclose(memory.current, current, atol=1e-4)
    fast = dataclasses.replace(obs, usv_velocity=command + 10.0)
    for _ in range(200):
        memory = rh_search.estimate_current(fast, memory, DT)
    assert float(jnp.linalg.norm(memory.current)) <= rh_search.CURRENT_MAX + 1e-12
    # The prediction moves with command + estimate: a current against the route
    # does not slow the predicted tracking of the HROV.
    m = _maneuver([0.0, 0.0], [0.0, 0.0], rh_search.NEVER)
    against = jnp.asarray([-0.2, 0.0])
    t, usv, hrov = rh_search.predict_path(params, obs, m, against)
    late = np.asarray(t) > 30
    np.testing.assert_allclose(np.asarray(usv - hrov)[late], 0.0, atol=0.5)


def test_predict_path_is_the_tracking_law_step_by_step(rng):
    """``predict_path`` (x and y components apart) gives the bits of a scan of
    ``track_velocity`` on (2,) vectors, for one- and two-phase maneuvers, an anchor
    and a current."""
    state = random_states(rng, 1)
    obs, memory = make_state(state, jnp.float32)
    obs = jax.tree.map(lambda x: x[0], obs)
    params = Params.create(jnp.float32)
    current = jnp.asarray([0.2, -0.3], jnp.float32)
    memory = rh_search.RhMemory.initial(params, obs.route_direction)
    pool = rh_search.candidates(obs, memory)
    pool = dataclasses.replace(
        pool,
        offset2=pool.offset2 + 7.0,
        switch=jnp.linspace(-5.0, 120.0, pool.switch.shape[0], dtype=jnp.float32),
    )

    def reference(m):
        h = params.rh_horizon / (rh_search.RH_SAMPLES - 1)
        t = h * jnp.arange(rh_search.RH_SAMPLES, dtype=jnp.float32)
        hrov = obs.hrov_position[:2] + t[:, None] * obs.hrov_velocity

        def step(p, inputs):
            v = rh_search.track_velocity(
                params, p, inputs[0], obs.hrov_velocity, m, inputs[1], current
            )
            return p + h * (v + current), p

        return jax.lax.scan(step, obs.usv_position[:2], (hrov, t))[1]

    got = jax.vmap(lambda m: rh_search.predict_path(params, obs, m, current)[1])
    got = jax.jit(got)
    want = jax.jit(jax.vmap(reference))
    np.testing.assert_array_equal(np.asarray(got(pool)), np.asarray(want(pool)))
