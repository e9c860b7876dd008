"""The contract every planner keeps in the simulator (docs/planners.md).

One suite over every registered planner and the examples:

* limits: the executed speed ≤ u_max, the tether within [L0, L_max] and changing by at
  most the release or recovery rate × Δt per step, the metrics' radius ≥ r_safe (the
  three facts the proof of unavoidability rests on, docs/avoidability.md), and a
  well-behaved planner never needs clipping;
* no access to the future: the first K/2 steps of a K-step run equal a K/2-step run,
  and a scenario's run does not depend on the batch it shares;
* determinism: the same run twice is the same, bit for bit;
* finite commands on degenerate states (USV over the HROV, a taut tether, a vessel on
  top of the USV, no vessel at all);
* the score comes from the simulator: a planner that reports a zero domain radius
  scores exactly as the planner it wraps.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.avoid.proof import speed_bound
from ttavo_jax.config.scenario import paper_scenario
from ttavo_jax.core.loop import SPEED_TOLERANCE, initial_usv, observe
from ttavo_jax.core.types import Command
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.registry import BUILTIN, for_config, load
from ttavo_jax.sim.build import build
from ttavo_jax.sim.rollout import rollout_batch

GRID = dict(heading_samples=40, speed_samples=5, boundary_samples=36, depth_layers=4)
EXAMPLES = ("examples/my_planner.py:PLANNER", "examples/my_planner_cpa.py:PLANNER")
# rh-search and rh-robust cost ~60× a VO step and compile slowly: marked slow (CI
# runs them).
SLOW = ("rh-search", "rh-robust")
PLANNERS = tuple(
    pytest.param(p, marks=pytest.mark.slow) if p in SLOW else p
    for p in (*BUILTIN, *EXAMPLES)
)
K = 300  # steps of 0.1 s: the head-on vessel reaches the pair within them


def _batch(reference: str, n: int = 2, spread: float = 1.0):
    """The paper scenario and n − 1 copies with the vessels shifted (copy i by
    i·spread·(−6, 4) m), float64."""
    sim = build(paper_scenario().replace(planner=reference), dtype=jnp.float64)
    config = sim.config.replace(**GRID)
    stack = functools.partial(jax.tree.map, lambda x: jnp.stack([jnp.asarray(x)] * n))
    params, scenario = stack(sim.params), stack(sim.scenario)
    shift = spread * jnp.arange(n)[:, None, None] * jnp.asarray([-6.0, 4.0, 0.0])
    obstacles = dataclasses.replace(
        scenario.obstacles, position=scenario.obstacles.position + shift
    )
    return config, params, dataclasses.replace(scenario, obstacles=obstacles)


@functools.cache
def _run(reference: str, n_steps: int = K, n: int = 2, spread: float = 1.0):
    with jax.enable_x64(True):
        config, params, scenario = _batch(reference, n, spread)
        traj, metrics = rollout_batch(config, params, scenario, n_steps, record=True)
        return config, params, jax.device_get(traj), jax.device_get(metrics)


@pytest.mark.parametrize("reference", PLANNERS)
def test_limits_hold_and_need_no_clipping(reference):
    _, params, traj, metrics = _run(reference)
    p = jax.tree.map(np.asarray, params)
    u_top = p.speed_max[:, None] * (1 + SPEED_TOLERANCE)
    assert np.all(traj.u_cmd >= 0) and np.all(traj.u_cmd <= u_top)
    length = traj.L_tet
    assert np.all(length >= p.tether_length_nominal[:, None])
    assert np.all(length <= p.tether_length_max[:, None])
    prev = np.concatenate([p.tether_length_nominal[:, None], length[:, :-1]], axis=1)
    dt = 0.1
    assert np.all(length - prev <= p.release_rate[:, None] * dt * (1 + 1e-9) + 1e-12)
    assert np.all(prev - length <= p.recovery_rate[:, None] * dt * (1 + 1e-9) + 1e-12)
    assert np.all(traj.r_tether >= p.usv_safety_radius[:, None, None])
    # The proof's own assumptions (avoid/proof.py): the water-relative speed within
    # its speed_bound (no current here), L_k ≤ L̄_k = max(L0, min(L_max, L0 +
    # L̇_rel·(k+1)Δt)), and the metrics' radius ≥ r_safe (above).
    config, params_b, _ = _batch(reference)
    with jax.enable_x64(True):
        one = jax.tree.map(lambda x: x[0], params_b)
        sim = build(paper_scenario(), dtype=jnp.float64)
        bound = float(speed_bound(sim.scenario, one, "kinematic"))
    ground = np.linalg.norm(traj.v_usv, axis=-1)
    assert np.all(ground <= bound)
    k = np.arange(length.shape[1])
    l0, lmax = p.tether_length_nominal[:, None], p.tether_length_max[:, None]
    cap = np.maximum(l0, np.minimum(lmax, l0 + p.release_rate[:, None] * (k + 1) * dt))
    assert np.all(length <= cap * (1 + 1e-12))
    np.testing.assert_array_equal(metrics.limit_violations, 0)
    np.testing.assert_array_equal(metrics.planner_error_step, -1)
    assert np.all(traj.command_finite) and not np.any(traj.limit_violation)


@pytest.mark.slow
@pytest.mark.parametrize("reference", PLANNERS)
def test_no_future_no_batch_coupling_deterministic(reference):
    _, _, traj, metrics = _run(reference)
    _, _, half, _ = _run(reference, K // 2)
    for name in ("p_usv", "u_cmd", "psi_cmd", "L_tet", "d_bd", "m_tet"):
        np.testing.assert_array_equal(
            getattr(traj, name)[:, : K // 2], getattr(half, name), err_msg=name
        )
    # Scenario 0 beside another second scenario (the same shapes: no recompilation).
    _, _, other, _ = _run(reference, K, 2, 2.5)
    assert not np.array_equal(other.p_usv[1], traj.p_usv[1])
    for name in ("p_usv", "u_cmd", "psi_cmd", "L_tet"):
        np.testing.assert_array_equal(getattr(traj, name)[0], getattr(other, name)[0])
    _run.cache_clear()
    _, _, again, metrics2 = _run(reference)
    for a, b in zip(jax.tree.leaves(traj), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(metrics.d_bd_min, metrics2.d_bd_min)


def _degenerate_observations(params, scenario):
    """Observations at t = 0 of four degenerate states (one scenario each)."""
    usv = initial_usv(scenario)
    hrov_xy = scenario.hrov_position[:2]
    base, _ = observe(scenario, usv, 0.0, jnp.int32(0), params.tether_length_nominal)
    over = dataclasses.replace(
        base,
        usv_position=base.usv_position.at[:2].set(hrov_xy),
        hrov_velocity=jnp.zeros(2),
    )
    depth = jnp.abs(scenario.hrov_position[2] - scenario.usv_position[2])
    taut = dataclasses.replace(
        over, tether_length=depth.astype(base.usv_position.dtype)
    )
    obstacles = base.obstacles
    on_top = dataclasses.replace(
        base,
        obstacles=dataclasses.replace(
            obstacles,
            position=obstacles.position.at[0, :2].set(base.usv_position[:2]),
        ),
    )
    empty = dataclasses.replace(
        base,
        obstacles=dataclasses.replace(
            obstacles, active=jnp.zeros_like(obstacles.active)
        ),
    )
    return {"over the HROV": over, "taut": taut, "on top": on_top, "no vessel": empty}


@pytest.mark.parametrize("reference", PLANNERS)
def test_finite_commands_on_degenerate_states(reference):
    with jax.enable_x64(True):
        config, params, scenario = _batch(reference, 1)
        one = functools.partial(jax.tree.map, lambda x: x[0])
        params, scenario = one(params), one(scenario)
        planner = for_config(config)
        for name, obs in _degenerate_observations(params, scenario).items():
            state = planner.init(params, obs)
            command, nxt = jax.jit(planner.step)(params, obs, state, scenario.dt)
            for field in ("speed", "heading", "tether_length"):
                value = float(getattr(command, field))
                assert np.isfinite(value), (name, field)
            for leaf in jax.tree.leaves(nxt):
                assert np.all(np.isfinite(np.asarray(leaf, float))), name


def _lying(reference: str) -> Planner:
    """``reference``'s commands, with diagnostics that claim a zero domain radius."""
    inner = load(reference)

    def configure(config):
        planner = for_config(config.replace(planner=reference))

        def step(params, obs, state, dt):
            cmd, nxt = planner.step(params, obs, state, dt)
            diag = dict(
                cmd.diagnostics or {}, r_disc=jnp.zeros_like(obs.obstacles.draft)
            )
            return dataclasses.replace(cmd, diagnostics=diag), nxt

        return Planner("liar", planner.init, step)

    return Planner("liar", inner.init, inner.step, configure=configure)


LIAR = _lying("tta-vo")


def test_a_planner_cannot_change_its_score_through_its_outputs():
    _, _, honest, m_honest = _run("tta-vo")
    _, _, liar, m_liar = _run(f"{__file__}:LIAR")
    np.testing.assert_array_equal(liar.r_disc, 0.0)  # what it reported …
    np.testing.assert_array_equal(liar.r_tether, honest.r_tether)  # … is not used
    for name in ("d_bd_min", "m_tet_min", "hull_clearance_min"):
        np.testing.assert_array_equal(getattr(m_liar, name), getattr(m_honest, name))


def test_bad_commands_are_counted_clipped_and_invalidate_runs():
    """A planner that asks for 10 m/s and a 5 m tether jump is clipped every step; one
    that returns NaN from step 20 marks its run invalid from there (never safe)."""
    _, _, traj, m = _run(f"{__file__}:GREEDY", 60)
    np.testing.assert_array_equal(m.limit_violations, 60)
    assert np.all(traj.limit_violation)
    np.testing.assert_allclose(traj.u_cmd, 1.3)
    np.testing.assert_allclose(np.diff(traj.L_tet, axis=1), 0.035, rtol=1e-9)
    _, _, traj, m = _run(f"{__file__}:BROKEN", 60)
    np.testing.assert_array_equal(m.planner_error_step, 20)
    assert not np.any(m.safe)
    assert np.all(traj.command_finite[:, :20]) and not np.any(
        traj.command_finite[:, 20:]
    )
    np.testing.assert_array_equal(traj.u_cmd[:, 20:], 0.0)


def _greedy_step(params, obs, state, dt):
    return Command(jnp.asarray(10.0), jnp.asarray(0.0), obs.tether_length + 5.0), state


def _broken_step(params, obs, state, dt):
    k = state["k"]
    speed = jnp.where(k >= 20, jnp.nan, 0.5)
    return Command(speed, jnp.asarray(0.0), obs.tether_length), {"k": k + 1}


GREEDY = Planner("greedy", lambda params, obs: {}, _greedy_step)
BROKEN = Planner("broken", lambda params, obs: {"k": jnp.int32(0)}, _broken_step)
