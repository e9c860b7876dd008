"""The rh-robust planner's estimators and predictions (planners/rh_robust).

* The constant-velocity Kalman filter against a NumPy reference (float64) on noisy
  tracks, and it reduces the error of the raw observations.
* The USV's own first-order model equals the simulator's ``usv_step`` for matching
  time constants (so the current estimate is exact without noise), and is the
  kinematic model at time constants 0.
* The HROV prediction along the planned route equals ``vehicles.hrov_at`` (the true
  motion) from the observation alone, through a turn and the stop at the end.
* The limits, no-future and finite-command contracts are tests/planners/
  test_contract.py's (every registered planner).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import Observation
from ttavo_jax.core.vehicles import hrov_at, usv_at_rest, usv_step
from ttavo_jax.planners.rh_robust import estimate, predict


def _np_kalman(zs, dt, sp, sv, qa):
    """Textbook CV Kalman filter (x, y, vx, vy), H = I, float64."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    g = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * qa**2
    q = np.zeros((4, 4))
    for a in range(2):
        idx = [a, a + 2]
        q[np.ix_(idx, idx)] = g
    r = np.diag([sp**2, sp**2, sv**2, sv**2])
    x, p = zs[0].copy(), r.copy()
    out = [x]
    for z in zs[1:]:
        x = f @ x
        p = f @ p @ f.T + q
        k = p @ np.linalg.inv(p + r)
        x = x + k @ (z - x)
        p = (np.eye(4) - k) @ p
        out.append(x)
    return np.array(out)


def test_kalman_filter_matches_numpy_reference_on_noisy_tracks():
    rng = np.random.default_rng(0)
    dt, sp, sv, qa, steps, n = 0.1, 1.0, 0.2, 0.05, 300, 3
    t = dt * np.arange(steps)
    p0 = rng.uniform(-100, 100, (n, 2))
    v = rng.uniform(-3, 3, (n, 2))
    true = np.concatenate(
        [p0[None] + t[:, None, None] * v[None], np.broadcast_to(v, (steps, n, 2))], -1
    )
    noise = np.concatenate(
        [
            sp * rng.standard_normal((steps, n, 2)),
            sv * rng.standard_normal((steps, n, 2)),
        ],
        -1,
    )
    zs = true + noise
    with jax.enable_x64(True):
        f, q = estimate.cv_matrices(dt, qa, jnp.float64)
        r = estimate.measurement_noise(sp, sv, jnp.float64)
        x, p = estimate.kalman_init(jnp.asarray(zs[0]), r)

        def body(carry, z):
            x, p = estimate.kalman_step(*carry, z, f, q, r)
            return (x, p), x

        _, xs = jax.lax.scan(body, (x, p), jnp.asarray(zs[1:]))
        got = np.concatenate([zs[:1], np.asarray(xs)])
    for i in range(n):
        ref = _np_kalman(zs[:, i], dt, sp, sv, qa)
        np.testing.assert_allclose(got[:, i], ref, rtol=1e-9, atol=1e-9)
    late = slice(100, None)
    err_raw = np.sqrt(np.mean((zs[late] - true[late])[..., :2] ** 2))
    err_kf = np.sqrt(np.mean((got[late] - true[late])[..., :2] ** 2))
    assert err_kf < 0.5 * err_raw


def _scenario(route, count, speed=0.8):
    from ttavo_jax.config.scenario import paper_scenario
    from ttavo_jax.sim.build import build

    sim = build(paper_scenario())
    s = sim.scenario
    pad = np.repeat(np.asarray(route[-1:], float), 2, 0)
    full = np.concatenate([np.asarray(route, float), pad])
    return dataclasses.replace(
        s,
        route=jnp.asarray(full, s.route.dtype),
        route_count=jnp.asarray(count, s.route_count.dtype),
        hrov_speed=jnp.asarray(speed, s.hrov_speed.dtype),
        current=jnp.asarray([0.1, -0.2], s.current.dtype),
        surge_time_constant=jnp.asarray(2.0, s.current.dtype),
        heading_time_constant=jnp.asarray(1.5, s.current.dtype),
        yaw_rate_max=jnp.asarray(0.3, s.current.dtype),
    )


def test_own_model_reproduces_the_first_order_usv_and_the_current():
    s = _scenario([[0, 0], [50, 0], [80, 30]], 3)
    state = usv_at_rest(jnp.zeros(3), jnp.asarray(0.0))
    surge, heading = jnp.asarray(0.0), jnp.asarray(0.0)
    current = jnp.zeros(2)
    rng = np.random.default_rng(1)
    for k in range(200):
        u_cmd, psi_cmd = rng.uniform(0, 1.3), rng.uniform(-np.pi, np.pi)
        if k % 20:
            psi_cmd = float(heading)  # hold most of the time
        state = usv_step("first-order", state, u_cmd, psi_cmd, s)
        surge, heading = estimate.model_step(
            surge, heading, u_cmd, psi_cmd, s.dt, 2.0, 1.5, 0.3
        )
        current = estimate.current_step(current, state.velocity, surge, heading, s.dt)
    np.testing.assert_allclose(surge, state.surge, atol=1e-5)
    np.testing.assert_allclose(heading, state.heading, atol=1e-5)
    np.testing.assert_allclose(current, s.current, atol=1e-3)  # low-pass: e^(-20/3)
    # time constants 0: the kinematic model
    u, psi = estimate.model_step(0.2, 0.1, 1.1, -2.0, 0.1, 0.0, 0.0, 10.0)
    np.testing.assert_allclose([u, psi], [1.1, -2.0], atol=1e-6)


def test_hrov_prediction_along_the_route_is_the_true_motion():
    s = _scenario([[0, 0], [40, 0], [60, 35], [20, 60]], 4)
    for t0 in (0.0, 30.0, 75.0):
        p, v, d = hrov_at(s, t0)
        obs = Observation(
            jnp.zeros(3),
            jnp.zeros(2),
            p,
            v,
            d,
            None,
            route=s.route,
            route_count=s.route_count,
        )
        ts = jnp.linspace(0.0, 120.0, 41)
        xy, vel = predict.hrov_along_route(obs, ts)
        for j, tj in enumerate(np.asarray(ts)):
            pt, vt, _ = hrov_at(s, t0 + tj)
            np.testing.assert_allclose(xy[j], pt[:2], atol=2e-3)
            np.testing.assert_allclose(vel[j], vt, atol=2e-3)
