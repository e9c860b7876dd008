"""The soft planner step and the differentiable rollout (core.soft, core.soft_rollout).

* As every temperature goes to 0 (× 1e-9) the soft step's command and tether length
  converge to ``plan_step``'s on random states that are not borderline (a decision
  within 1e-4 of its threshold, or a near-tie of the selection), for the paper method
  and for tta-vo with every docs/method.md §3 extension.
* Gradients: ``jax.test_util.check_grads`` (order 1, fwd and rev, float64) on the soft
  step; no NaN in gradients on 64 random states (float32), overstretched tethers
  included. Finite differences vs reverse mode on a short soft rollout (float64) are in
  tests/studies/test_tuning.py (they share the tiny tuning run's compilation).
* The rollout's step is checkpointed (``remat`` in the gradient's jaxpr).

Coarse candidate grids keep the compilations short; the relaxation does not depend on
the grid size.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_state, random_states
from jax.test_util import check_grads

from ttavo_jax.config.scenario import parse_scenario
from ttavo_jax.core import geometry
from ttavo_jax.core.loop import initial_usv, observe
from ttavo_jax.core.soft_rollout import soft_rollout
from ttavo_jax.core.tether import tether_excess
from ttavo_jax.core.types import Config, Params
from ttavo_jax.planners.registry import for_config
from ttavo_jax.planners.tta_vo import relaxation, soft
from ttavo_jax.planners.tta_vo.planner import (
    evade,
    plan_step,
    prelude,
    selection_cost,
    window_size,
)
from ttavo_jax.planners.tta_vo.soft import Temperatures, soft_plan_step
from ttavo_jax.planners.tta_vo.vo import (
    candidate_headings,
    candidate_speeds,
    candidate_velocities,
    velocity_clearance,
)
from ttavo_jax.sim.build import build

DT = 0.1
GRID = dict(heading_samples=40, speed_samples=5, boundary_samples=36, depth_layers=4)
TUNED = (
    "weight_tracking",
    "weight_smoothness",
    "weight_speed",
    "release_threshold",
    "horizon",
    "release_rate",
    "distance_gain",
    "tracking_distance",
)
ALL_EXTENSIONS = dict(
    risk_screening="domain",
    emergency="max-clearance",
    tether_constraint="soft",
    recovery_guard=True,
)


def _take(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def _config(params: Params, **changes) -> Config:
    return Config(**GRID).replace(window_headings=window_size(params), **changes)


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(20240613)
    return make_state(random_states(rng, 64))


def _margins(config, params, obs, memory):
    """Distances of the hard step's decisions from their thresholds (one state).

    VO clearances of v_nom and of every admissible candidate, the risk screening
    distance, the release trigger, the tether excess, the gap between the two best
    costs of each choice set and (max-clearance) the gap below the worst-clearance
    maximum. Small values mark a borderline state.
    """
    pre = prelude(config, params, obs, memory, DT)
    ev = evade(config, params, obs, memory, pre)
    obstacles = obs.obstacles
    headings = candidate_headings(config, params, pre.heading_nom)[ev.heading_index]
    vel = candidate_velocities(headings, candidate_speeds(config, params))
    clear = velocity_clearance(
        config, params, obstacles, pre.r0, pre.a, pre.b, pre.sd0, pre.r_disc, vel
    )
    clear_nom = velocity_clearance(
        config, params, obstacles, pre.r0, pre.a, pre.b, pre.sd0, pre.r_disc, pre.v_nom
    )
    adm_h = jnp.abs(geometry.wrap(headings - memory.heading_cmd)) <= (
        params.heading_step_max
    )
    adm = jnp.broadcast_to(adm_h[:, None], clear.shape[:-1])
    act = obstacles.active
    inf = jnp.inf
    gap_vo = jnp.abs(clear - config.vo_margin)
    vo = jnp.min(jnp.where(adm[..., None] & act, gap_vo, inf))
    vo_nom = jnp.min(jnp.where(act, jnp.abs(clear_nom - config.vo_margin), inf))
    if config.risk_screening == "center":
        d = jnp.linalg.norm(obstacles.position[:, :2] - obs.usv_position[:2], axis=1)
    else:
        d = pre.sd0 - pre.r_disc
    risk = jnp.min(jnp.where(act, jnp.abs(d - params.risk_distance), inf))
    trigger = jnp.abs(pre.distance_3d - params.release_threshold * memory.tether_length)
    excess = tether_excess(vel, pre.separation_dir, obs.hrov_velocity, pre.c_xy)
    tether = jnp.min(jnp.where(adm, jnp.abs(excess), inf))
    cost = selection_cost(params, vel, pre.v_nom, obs.usv_velocity)
    pre_set = adm & ~ev.forbidden

    def two_best_gap(choice):
        c = jnp.sort(jnp.where(choice, cost, inf).reshape(-1))
        return jnp.where(jnp.isfinite(c[1]), c[1] - c[0], inf)

    ties = jnp.minimum(two_best_gap(pre_set), two_best_gap(pre_set & (excess <= 0)))
    ties = jnp.where(pre.nominal_safe, inf, ties)
    worst = jnp.min(jnp.where(pre.in_risk, clear, inf), axis=-1)
    worst_adm = jnp.where(adm, worst, -inf)
    gap = jnp.max(worst_adm) - worst_adm
    weight_sum = params.weight_tracking + params.weight_smoothness + params.weight_speed
    cost_adm = jnp.where(adm, cost, 0.0)
    span = soft.MAX_CLEARANCE_TIE_WEIGHT * jnp.max(cost_adm) / weight_sum
    # Candidates within span of the maximum but not tied with it exactly.
    near_top = jnp.min(jnp.where(adm & (gap > 0), gap - span, inf))
    relevant = (config.emergency == "max-clearance") & ~pre.nominal_safe
    near_top = jnp.where(relevant & ~ev.has_choice, jnp.maximum(near_top, 0.0), inf)
    return jnp.stack([vo, vo_nom, risk, trigger, tether, ties, near_top])


@pytest.mark.parametrize(
    "changes",
    [
        {},
        dict(ALL_EXTENSIONS, weight_speed=0.5),
    ],
    ids=["tta-vo", "tta-vo+all"],
)
@pytest.mark.slow
def test_soft_step_converges_to_hard(states, changes):
    changes = dict(changes)
    params = Params.create(jnp.float64, weight_speed=changes.pop("weight_speed", 0.0))
    config = _config(params, **changes)
    obs, memory = states
    n = obs.usv_position.shape[0]

    temps = Temperatures.create(jnp.float64)

    def one(o, m):  # one compilation per variant
        hard = plan_step(config, params, o, m, DT)[0]
        coarse = soft_plan_step(config, params, temps, o, m, DT)[0]
        fine = soft_plan_step(config, params, temps.scaled(1e-9), o, m, DT)[0]
        return hard, coarse, fine, _margins(config, params, o, m)

    hard, coarse, fine, margins = jax.jit(jax.vmap(one))(obs, memory)
    border = np.any(np.asarray(margins) < 1e-4, axis=1)
    assert border.mean() < 0.25, f"{border.sum()} of {n} states borderline"
    modes = np.asarray(hard.mode)[~border]
    assert len(set(modes.tolist())) >= 2  # the check covers several modes
    v_err = np.linalg.norm(np.asarray(fine.velocity_cmd - hard.velocity_cmd), axis=1)
    l_err = np.abs(np.asarray(fine.tether_length - hard.tether_length))
    h_err = np.abs(np.asarray(geometry.wrap(fine.heading_cmd - hard.heading_cmd)))
    ok = ~border
    assert np.all(v_err[ok] < 1e-6), (np.flatnonzero(ok & (v_err >= 1e-6)), v_err)
    assert np.all(l_err[ok] < 1e-9)
    assert np.all(h_err[ok] < 1e-6)
    emergency = np.asarray(hard.mode) == 2
    assert np.all(np.abs(np.asarray(fine.p_emergency) - emergency)[ok] < 1e-6)
    # At the default temperatures the step is really soft (it differs somewhere).
    coarse_err = np.linalg.norm(np.asarray(coarse.velocity_cmd - hard.velocity_cmd), 1)
    assert np.max(coarse_err) > 1e-3


def _step_outputs(config, temps, obs, memory):
    def f(values, usv_position, tether_length):
        params = Params.create(jnp.float64).replace(**values)
        o = dataclasses.replace(obs, usv_position=usv_position)
        m = dataclasses.replace(memory, tether_length=tether_length)
        plan, nxt = soft_plan_step(config, params, temps, o, m, DT)
        return plan.velocity_cmd, plan.tether_length, jnp.sin(plan.heading_cmd)

    return f


def _evasive_states(states, config, count):
    """Indices of states whose v_nom is forbidden with probability in (0.05, 0.95)."""
    obs, memory = states
    params = Params.create(jnp.float64)
    temps = Temperatures.create(jnp.float64, clearance=2.0, release=2.0)
    plan, _ = jax.jit(
        jax.vmap(lambda o, m: soft_plan_step(config, params, temps, o, m, DT))
    )(obs, memory)
    p = np.asarray(plan.p_forbidden_nom)
    idx = np.flatnonzero((p > 0.05) & (p < 0.95))
    assert len(idx) >= count
    return idx[:count], temps


@pytest.mark.slow
def test_check_grads_soft_step(states):
    """The paper configuration (the extensions' gradients: the NaN test below and the
    finite differences of tests/studies/test_tuning.py)."""
    params = Params.create(jnp.float64)
    config = _config(params)
    idx, temps = _evasive_states(states, config, 1)
    obs, memory = states
    for i in idx:
        o, m = _take(obs, i), _take(memory, i)
        f = jax.jit(_step_outputs(config, temps, o, m))
        values = {k: getattr(params, k) for k in TUNED}
        check_grads(
            f,
            (values, o.usv_position, m.tether_length),
            order=1,
            modes=("fwd", "rev"),
            eps=1e-6,
            atol=1e-4,
            rtol=1e-4,
        )


@pytest.mark.slow
def test_no_nan_gradients_on_random_states(states):
    """float32 (the tuning's default dtype; float64 is covered by check_grads and the
    finite differences of tests/studies/test_tuning.py), every extension on."""
    dtype = jnp.float32
    obs, memory = jax.tree.map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
        states,
    )
    params = Params.create(dtype)
    config = _config(params, **ALL_EXTENSIONS)
    temps = Temperatures.create(dtype)

    def f(p, o, m):
        plan, nxt = soft_plan_step(config, p, temps, o, m, DT)
        return (
            jnp.sum(plan.velocity_cmd)
            + plan.tether_length
            + jnp.sin(plan.heading_cmd)
            + plan.p_emergency
        )

    grads = jax.jit(
        jax.vmap(jax.grad(f, argnums=(0, 1, 2), allow_int=True), (None, 0, 0))
    )(params, obs, memory)
    floats = [
        x
        for x in jax.tree.leaves(grads)
        if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
    ]
    bad = [int(np.sum(~np.isfinite(np.asarray(x)))) for x in floats]
    assert sum(bad) == 0, bad
    # overstretched states are among them
    assert np.any(
        np.asarray(states[1].tether_length)
        < np.linalg.norm(
            np.asarray(states[0].hrov_position - states[0].usv_position), axis=1
        )
    )


# ------------------------------------------------------------------------ rollout
SHORT = {
    "scenario": {"duration": 3.0, "dt": 0.1},
    "usv": {"position": [0.0, 0.0, 0.0]},
    "hrov": {
        "position": [0.0, 0.0, -15.0],
        "route": [[0.0, 0.0], [200.0, 0.0]],
        "speed": 1.2,
    },
    "obstacle": [
        {
            "length": 8.0,
            "beam": 3.0,
            "draft": 1.5,
            "speed": 0.8,
            "heading_deg": 175.0,
            "position": [24.0, 2.0, 0.0],
        }
    ],
    "params": dict(GRID),
}


@pytest.fixture(scope="module")
def short():
    sim = build(parse_scenario(SHORT, "short.toml"), dtype=jnp.float64)
    config = sim.config.replace(window_headings=window_size(sim.params))
    return config, sim.params, sim.scenario, sim.n_steps


@pytest.mark.slow
def test_rollout_step_is_checkpointed(short):
    config, params, scenario, n_steps = short
    planner = relaxation.configured(config)
    own = {k: jnp.asarray(v, jnp.float64) for k, v in planner.defaults().items()}
    params = params.replace(planner=own)

    def f(p):
        return soft_rollout(planner, config, p, scenario, 4)[0]

    text = str(jax.make_jaxpr(jax.grad(f))(params))
    assert "checkpoint" in text or "remat" in text


@pytest.mark.slow
def test_relaxation_planner_is_the_soft_step(short):
    """TTA-VO's relaxation (the planner ``ttavo tune`` differentiates) is
    ``soft_plan_step`` with the temperatures of ``params.planner``."""
    config, params, scenario, _ = short
    hard = for_config(config)
    relax = hard.relaxation
    assert not hard.differentiable and relax.differentiable
    assert relax is relaxation.configured(config)  # cached: one compilation
    assert [p.name for p in relax.params] == list(relaxation.NAMES)
    temps = Temperatures.create(jnp.float64, cost=0.01)
    own = {k: getattr(temps, k) for k in relaxation.NAMES}
    length = params.tether_length_nominal
    obs, _ = observe(scenario, initial_usv(scenario), 0.0 * scenario.dt, 0, length)
    memory = relax.init(params, obs)
    cmd, nxt = relax.step(params.replace(planner=own), obs, memory, DT)
    want, want_nxt = soft_plan_step(config, params, temps, obs, memory, DT)
    np.testing.assert_array_equal(cmd.speed, want.speed_cmd)
    np.testing.assert_array_equal(cmd.heading, want.heading_cmd)
    np.testing.assert_array_equal(cmd.tether_length, want.tether_length)
    np.testing.assert_array_equal(cmd.diagnostics["p_emergency"], want.p_emergency)
    for a, b in zip(jax.tree.leaves(nxt), jax.tree.leaves(want_nxt), strict=True):
        np.testing.assert_array_equal(a, b)


def test_log1mexp_is_stable():
    x = jnp.asarray([-jnp.inf, -50.0, -1.0, -0.5, -1e-8, 0.0])
    got = np.asarray(soft.log1mexp(x))
    xs = np.asarray([-np.inf, -50.0, -1.0, -0.5, -1e-8])
    with np.errstate(divide="ignore"):
        want = np.where(xs < -np.log(2), np.log1p(-np.exp(xs)), np.log(-np.expm1(xs)))
    np.testing.assert_allclose(got[:5], want, rtol=1e-12)
    assert np.isfinite(got[5])
    g = np.asarray(jax.vmap(jax.grad(soft.log1mexp))(x))
    assert np.all(np.isfinite(g))


def test_temperatures_scaled_and_create():
    t = Temperatures.create(jnp.float64, cost=0.5)
    s = t.scaled(0.1)
    assert float(s.cost) == pytest.approx(0.05)
    assert float(s.clearance) == pytest.approx(0.1 * Temperatures.clearance)
    with pytest.raises(KeyError):
        Temperatures.create(jnp.float64, bogus=1.0)
