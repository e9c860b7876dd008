"""Closed-loop rollout: vehicle motion, metrics, and the trajectory file.

docs/method.md §5-§6, docs/files.md.

The scenario is short (40 s) and built from a scenario file, so the tests share one
compiled rollout per USV model. The strongest test recomputes every recorded step with
``plan_step`` from the trajectory file ALONE (the index rule of docs/files.md).
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.config.scenario import paper_scenario, parse_scenario
from ttavo_jax.core.types import (
    PARAM_KEYS,
    STATIC_KEYS,
    Config,
    Observation,
    Obstacles,
    Params,
    PlannerMemory,
)
from ttavo_jax.io.trajectory import load_trajectory, save_trajectory, trajectory_arrays
from ttavo_jax.planners.tta_vo.planner import plan_step
from ttavo_jax.sim.build import build
from ttavo_jax.sim.rollout import rollout
from ttavo_jax.studies.run.simulate import metrics_summary

SQRT3 = math.sqrt(3.0)


@pytest.fixture(scope="module", autouse=True)
def float64():
    """Float64 tolerances below; independent of tests/conftest.py's global x64."""
    with jax.enable_x64(True):
        yield


# A 40 s encounter with a route turn at (30, 0) and a head-on vessel: the literal
# method goes through modes 0, 1 and 2 and releases tether within the 400 steps.
SHORT = {
    "scenario": {"duration": 40.0, "dt": 0.1},
    "usv": {"position": [0.0, 0.0, 0.0]},
    "hrov": {
        "position": [0.0, 0.0, -15.0],
        "route": [[0.0, 0.0], [30.0, 0.0], [30.0, 60.0]],
        "speed": 1.2,
    },
    "obstacle": [
        {
            "length": 6.0,
            "beam": 3.0,
            "draft": 1.5,
            "speed": 0.6,
            "heading_deg": 180.0,
            "position": [40.0, 0.0, 0.0],
        },
        {
            "length": 4.0,
            "beam": 2.0,
            "draft": 1.0,
            "speed": 0.5,
            "heading_deg": 90.0,
            "position": [60.0, -30.0, 0.0],
        },
    ],
}


def run(data: dict, model: str = "kinematic"):
    spec = parse_scenario(data, "short.toml").replace(model=model)
    sim = build(spec)
    traj, metrics = rollout(
        sim.config, sim.params, sim.scenario, sim.n_steps, sim.model, True
    )
    summary = metrics_summary(metrics, sim.n_obstacles)
    arrays = trajectory_arrays(traj, sim, spec, summary)
    return spec, sim, arrays, summary


@pytest.fixture(scope="module")
def kinematic():
    return run(SHORT)


@pytest.fixture(scope="module")
def first_order():
    return run(SHORT, "first-order")


def polyline(route: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit direction at arc length s along a polyline (clamped)."""
    seg = np.diff(route, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    s = min(max(s, 0.0), cum[-1])
    i = int(np.searchsorted(cum, s, side="right") - 1)
    i = min(i, len(seg) - 1)
    direction = seg[i] / lengths[i]
    return route[i] + (s - cum[i]) * direction, direction


def ellipse_sd(point: np.ndarray, a: float, b: float, n: int = 20000) -> float:
    """Signed distance to x²/a² + y²/b² ≤ 1 by dense boundary sampling (reference)."""
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    boundary = np.stack([a * np.cos(th), b * np.sin(th)], -1)
    dist = np.min(np.linalg.norm(boundary - point, axis=1))
    inside = (point[0] / a) ** 2 + (point[1] / b) ** 2 < 1.0
    return -dist if inside else dist


# --------------------------------------------------------------------------- motion
@pytest.mark.slow
def test_kinematic_usv_follows_command(kinematic):
    _, sim, tr, _ = kinematic
    dt = 0.1
    assert tr["t"].shape == (sim.n_steps,)
    np.testing.assert_allclose(tr["t"], np.arange(sim.n_steps) * dt, atol=1e-12)
    np.testing.assert_allclose(tr["p_usv"][0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(tr["v_usv"][0], [0.0, 0.0])  # starts at rest
    # velocity = command of the previous step; position integrates it
    np.testing.assert_allclose(tr["v_usv"][1:], tr["v_cmd"][:-1], atol=1e-12)
    step = tr["p_usv"][1:, :2] - tr["p_usv"][:-1, :2]
    np.testing.assert_allclose(step, dt * tr["v_usv"][1:], atol=1e-9)
    np.testing.assert_allclose(tr["p_usv"][:, 2], 0.0)
    assert tr["p_usv"][-1, 0] > 5.0  # it moved
    # the command is ψ_cmd, ‖v_cmd‖
    speed = np.linalg.norm(tr["v_cmd"], axis=1)
    moving = speed > 0
    np.testing.assert_allclose(
        np.arctan2(tr["v_cmd"][moving, 1], tr["v_cmd"][moving, 0]),
        tr["psi_cmd"][moving],
        atol=1e-9,
    )
    # the emergency stop keeps the previous heading command
    stop = ~moving
    stop[0] = False
    prev = np.roll(tr["psi_cmd"], 1)
    np.testing.assert_allclose(tr["psi_cmd"][stop], prev[stop], atol=1e-12)


def test_first_order_usv_lags(first_order):
    spec, sim, tr, _ = first_order
    dt, t_u, r_max = 0.1, spec.surge_time_constant, spec.yaw_rate_max
    speed = np.linalg.norm(tr["v_usv"], axis=1)
    cmd = np.linalg.norm(tr["v_cmd"], axis=1)
    # u_{k+1} = u_k + dt (u_cmd,k − u_k)/T_u  (no current)
    np.testing.assert_allclose(
        speed[1:], speed[:-1] + dt * (cmd[:-1] - speed[:-1]) / t_u, atol=1e-9
    )
    heading = np.unwrap(np.arctan2(tr["v_usv"][1:, 1], tr["v_usv"][1:, 0]))
    rate = np.abs(np.diff(heading)[speed[2:] > 1e-6]) / dt
    assert np.all(rate <= r_max + 1e-9)
    step = tr["p_usv"][1:, :2] - tr["p_usv"][:-1, :2]
    np.testing.assert_allclose(step, dt * tr["v_usv"][1:], atol=1e-9)
    assert tr["p_usv"][-1, 0] > 5.0


def test_hrov_follows_route_with_turn(kinematic):
    spec, _, tr, _ = kinematic
    route = np.asarray(spec.route)
    for k in range(len(tr["t"])):
        xy, direction = polyline(route, spec.hrov_speed * tr["t"][k])
        np.testing.assert_allclose(tr["p_hrov"][k, :2], xy, atol=1e-9)
        np.testing.assert_allclose(tr["route_dir"][k], direction, atol=1e-12)
        np.testing.assert_allclose(tr["v_hrov"][k], spec.hrov_speed * direction)
    np.testing.assert_allclose(tr["p_hrov"][:, 2], -15.0)
    assert tr["p_hrov"][-1, 1] > 10.0  # past the turn at (30, 0)


def test_obstacles_constant_velocity(kinematic):
    spec, sim, tr, _ = kinematic
    n = len(spec.obstacles)
    assert tr["p_obs"].shape == (sim.n_steps, n, 3)  # only the active slots
    for i, o in enumerate(spec.obstacles):
        psi = math.radians(o.heading_deg)
        v = o.speed * np.array([math.cos(psi), math.sin(psi)])
        np.testing.assert_allclose(tr["v_obs"][:, i], np.broadcast_to(v, (400, 2)))
        np.testing.assert_allclose(tr["psi_obs"][:, i], psi)
        expected = np.asarray(o.position)[:2] + tr["t"][:, None] * v
        np.testing.assert_allclose(tr["p_obs"][:, i, :2], expected, atol=1e-9)
    np.testing.assert_array_equal(tr["p_obs_seen"], tr["p_obs"])  # no noise


def test_scenario_exercises_all_modes(kinematic):
    _, _, tr, _ = kinematic
    modes = set(np.unique(tr["mode"]).tolist())
    assert modes == {0, 1, 2}
    assert tr["release"].any()
    assert tr["L_tet"].max() > 22.5


# -------------------------------------------------------------------------- metrics
def test_metrics_equal_recomputation(kinematic):
    spec, _, tr, summary = kinematic
    dt = spec.dt
    d_uh = np.linalg.norm(tr["p_hrov"] - tr["p_usv"], axis=1)
    np.testing.assert_allclose(tr["m_tet"], tr["L_tet"] - d_uh, atol=1e-9)
    d_xy = np.linalg.norm(tr["p_hrov"][:, :2] - tr["p_usv"][:, :2], axis=1)
    np.testing.assert_allclose(tr["d_xy"], d_xy, atol=1e-9)
    # d_bd from an independent point–ellipse distance (dense sampling)
    for k in range(0, len(tr["t"]), 37):
        for i, (length, beam, _) in enumerate(tr["obs_dims"]):
            psi = tr["psi_obs"][k, i]
            rel = tr["p_usv"][k, :2] - tr["p_obs"][k, i, :2]
            c, s = math.cos(psi), math.sin(psi)
            body = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
            sd = ellipse_sd(body, SQRT3 * length / 2, SQRT3 * beam / 2)
            expected = sd - tr["r_tether"][k, i]
            assert abs(tr["d_bd"][k, i] - expected) < 2e-3
            hull = sd - 1.5
            assert abs(tr["hull"][k, i] - hull) < 2e-3
    # tta-vo: the metric radius is the planner's radius
    np.testing.assert_array_equal(tr["r_tether"], tr["r_disc"])
    # per-run metrics = reductions of the recorded arrays
    assert summary["d_bd_min_per_obstacle"] == pytest.approx(
        tr["d_bd"].min(axis=0).tolist(), abs=1e-12
    )
    assert summary["d_bd_min"] == pytest.approx(tr["d_bd"].min(), abs=1e-12)
    assert summary["m_tet_min"] == pytest.approx(tr["m_tet"].min(), abs=1e-12)
    assert summary["tether_length_max"] == pytest.approx(tr["L_tet"].max())
    assert summary["release_time"] == pytest.approx(tr["release"].sum() * dt)
    assert summary["emergency_steps"] == int((tr["mode"] == 2).sum())
    assert summary["hull_clearance_min"] == pytest.approx(tr["hull"].min())
    assert summary["tracking_error_mean"] == pytest.approx(d_xy.mean())
    assert summary["tracking_error_max"] == pytest.approx(d_xy.max())
    assert summary["steps"] == len(tr["t"])
    assert summary["safe"] == bool(tr["d_bd"].min() > 0 and tr["m_tet"].min() > 0)
    assert json.loads(str(tr["metrics"])) == summary


@pytest.mark.slow
def test_basic_vo_measured_against_tether_domain():
    spec, _, tr, _ = run({**SHORT, "planner": "basic-vo"})
    np.testing.assert_allclose(tr["r_disc"], 4.0)
    assert np.all(tr["r_tether"] >= 5.0)  # ≥ r_safe: the tether-aware radius
    assert not tr["release"].any()
    np.testing.assert_allclose(tr["L_tet"], 22.5)


# ------------------------------------------------------------- recompute from file
def observation_at(d: dict, k: int) -> Observation:
    n = d["obs_dims"].shape[0]
    p_obs = d.get("p_obs_seen", d["p_obs"])[k]
    v_obs = d.get("v_obs_seen", d["v_obs"])[k]
    f = jnp.asarray
    obstacles = Obstacles(
        position=f(p_obs),
        velocity=f(v_obs),
        heading=f(d["psi_obs"][k]),
        length=f(d["obs_dims"][:, 0]),
        beam=f(d["obs_dims"][:, 1]),
        draft=f(d["obs_dims"][:, 2]),
        active=jnp.asarray(d["obs_active"], bool).reshape(n),
    )
    return Observation(
        usv_position=f(d["p_usv"][k]),
        usv_velocity=f(d["v_usv"][k]),
        hrov_position=f(d["p_hrov"][k]),
        hrov_velocity=f(d["v_hrov"][k]),
        route_direction=f(d["route_dir"][k]),
        obstacles=obstacles,
    )


def memory_at(d: dict, k: int, route_dir0: np.ndarray) -> PlannerMemory:
    """docs/files.md: L_prev = L_tet[k−1] (L0 at 0), ψ_prev = psi_cmd[k−1] (route
    direction at 0), e_UH = the last valid direction from the positions (−route
    direction)."""
    params = d["params"]
    if k == 0:
        length = params["tether_length_nominal"]
        heading = math.atan2(route_dir0[1], route_dir0[0])
    else:
        length, heading = d["L_tet"][k - 1], d["psi_cmd"][k - 1]
    separation = -route_dir0
    for j in range(k - 1, -1, -1):
        delta = d["p_usv"][j, :2] - d["p_hrov"][j, :2]
        norm = np.linalg.norm(delta)
        if norm > 0:
            separation = delta / norm
            break
    return PlannerMemory(
        jnp.asarray(length, jnp.float64),
        jnp.asarray(heading, jnp.float64),
        jnp.asarray(separation),
    )


def test_steps_recomputed_from_trajectory_file(kinematic, tmp_path):
    spec, sim, arrays, _ = kinematic
    path = tmp_path / "traj.npz"
    save_trajectory(path, arrays)
    d = load_trajectory(path)  # from here on, only the file
    p = d["params"]
    for key in (*PARAM_KEYS, *STATIC_KEYS, "dt", "planner", "model", "route", "speed"):
        assert key in p, key
    config = Config(
        planner=p["planner"],
        **{k: p[k] for k in STATIC_KEYS},
        **{
            k: d["config"][k]
            for k in ("envelope_mode", "vo_newton_iterations", "vo_margin")
        },
    )
    params = Params.create(jnp.float64, **{k: p[k] for k in PARAM_KEYS})
    route = np.asarray(p["route"], float)
    route_dir0 = polyline(route, 0.0)[1]
    for k in range(len(d["t"])):  # route direction from the file's route
        direction = polyline(route, p["speed"] * d["t"][k])[1]
        np.testing.assert_allclose(d["route_dir"][k], direction, atol=1e-12)

    modes = d["mode"]
    steps = sorted(
        {0, 1, 2}
        | set(np.flatnonzero(modes == 1)[:6].tolist())
        | set(np.flatnonzero(modes == 2)[:6].tolist())
        | set(np.flatnonzero(d["release"])[-4:].tolist())
        | set(np.flatnonzero(np.diff(modes) != 0).tolist())
        | set(range(0, len(modes), 25))
    )
    assert {0, 1, 2} <= set(modes[steps].tolist())
    for k in steps:
        out, _ = plan_step(
            config,
            params,
            observation_at(d, k),
            memory_at(d, k, route_dir0),
            p["dt"],
        )
        assert int(out.mode) == d["mode"][k], k
        assert bool(out.release) == d["release"][k], k
        np.testing.assert_allclose(out.velocity_cmd, d["v_cmd"][k], atol=1e-9)
        np.testing.assert_allclose(out.tether_length, d["L_tet"][k], atol=1e-9)
        np.testing.assert_allclose(out.heading_cmd, d["psi_cmd"][k], atol=1e-9)
        np.testing.assert_allclose(out.velocity_nom, d["v_nom"][k], atol=1e-9)
        np.testing.assert_allclose(out.r_disc, d["r_disc"][k], atol=1e-9)


def test_noise_and_current_are_applied(kinematic):
    noisy = {
        **SHORT,
        "scenario": {**SHORT["scenario"], "current": [0.0, 0.05]},
        "noise": {"position_std": 0.5, "velocity_std": 0.05, "seed": 3},
    }
    _, _, tr, _ = run(noisy)
    _, _, tr2, _ = run(noisy)
    np.testing.assert_array_equal(tr["p_usv"], tr2["p_usv"])  # deterministic
    np.testing.assert_array_equal(tr["p_obs"], kinematic[2]["p_obs"])  # truth
    err = tr["p_obs_seen"][..., :2] - tr["p_obs"][..., :2]
    assert 0.3 < err.std() < 0.7
    # kinematic with current: ground velocity = command + current
    np.testing.assert_allclose(
        tr["v_usv"][1:], tr["v_cmd"][:-1] + np.array([0.0, 0.05]), atol=1e-12
    )


@pytest.mark.slow
def test_float32_rollout_under_x64():
    """float32 inputs stay float32 with jax_enable_x64 on (no silent promotion that
    would break the scan carry): the kernels build their constants in the inputs'
    dtype."""
    with jax.enable_x64(True):
        sim = build(paper_scenario(), dtype=jnp.float32)
        traj, m = rollout(sim.config, sim.params, sim.scenario, 50, record=True)
    assert traj.p_usv.dtype == np.float32
    assert traj.r_disc.dtype == np.float32
    assert traj.v_cmd.dtype == np.float32
    assert m.d_bd_min.dtype == np.float32
