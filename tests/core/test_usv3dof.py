"""The 3-DOF Otter model and its autopilot (docs/method.md §5 "The 3-DOF model").

The reference here is an independent float64 NumPy integration of the same equations,
written from the published data (Fossen 2021; otter.py) without calling the package:
its constants are re-derived below, its plant is integrated with RK4 at a step ten
times finer, and its autopilot is sampled like the package's (every Δt/2).
"""

from __future__ import annotations

import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.avoid.proof import speed_bound as proof_speed_bound
from ttavo_jax.core import autopilot, usv3dof
from ttavo_jax.core.geometry import wrap
from ttavo_jax.core.types import Params
from ttavo_jax.core.vehicles import DOF3_SUBSTEPS, UsvState, usv_at_rest, usv_step

# ---------------------------------------------------------------- NumPy reference
G = 9.81
M_TOT, M_HULL = 80.0, 55.0
XG = (55 * 0.2 + 25 * 0.05) / 80
IZ = 55 * 0.5**2 + 55 * XG**2 + 25 * 0.05**2  # about the origin, as otter.py builds it
M11 = M_TOT + 0.1 * M_HULL
M22 = M_TOT + 1.5 * M_HULL
M66 = IZ + M_TOT * XG**2 + 1.7 * IZ
M26 = M_TOT * XG
MASS = np.array([[M11, 0, 0], [0, M22, M26], [0, M26, M66]])
D_U, D_V, D_R = 24.4 * G / (6 * 0.5144), M22 / 1.0, M66 / 1.0
T_MAX, T_MIN = 0.5 * 24.4 * G, -0.5 * 13.6 * G
KP, KN = 0.02216 / 2, 0.01289 / 2
YP = 0.395
DRAFT = (80 / 1025) / (2 * 0.4 * 0.25 * 2.0)
CD = np.interp(0.25 / (2 * DRAFT), [0.5585, 0.6464], [1.0836, 0.9986])
STATIONS = np.linspace(-1.0, 1.0, 21)


def np_accel(nu, t_port, t_stbd):
    u, v, r = nu
    w = v + STATIONS * r
    q = 0.5 * 1026 * DRAFT * CD * 0.1 * np.abs(w) * w
    tau = np.array(
        [
            t_port + t_stbd + M_TOT * v * r + M_TOT * XG * r * r - D_U * u,
            -M_TOT * u * r - D_V * v - q.sum(),
            YP * (t_stbd - t_port)
            - M_TOT * XG * u * r
            - D_R * (1 + 10 * abs(r)) * r
            - (STATIONS * q).sum(),
        ]
    )
    return np.linalg.solve(MASS, tau)


def np_thrust(n):
    n = np.clip(n, -math.sqrt(-T_MIN / KN), math.sqrt(T_MAX / KP))
    return np.where(n > 0, KP, KN) * n * np.abs(n)


def np_deriv(y, n_cmd, current):
    psi, nu, n = y[2], y[3:6], y[6:8]
    rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
    th = np_thrust(n)
    return np.concatenate(
        [rot @ nu[:2] + current, [nu[2]], np_accel(nu, *th), (n_cmd - n) / 0.1]
    )


def np_rk4(y, n_cmd, current, h, n_sub):
    hh = h / n_sub
    for _ in range(n_sub):
        k1 = np_deriv(y, n_cmd, current)
        k2 = np_deriv(y + hh / 2 * k1, n_cmd, current)
        k3 = np_deriv(y + hh / 2 * k2, n_cmd, current)
        k4 = np_deriv(y + hh * k3, n_cmd, current)
        y = y + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def wrap_np(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def np_closed_loop(speed_cmd, heading_cmd, dt, r_max=0.3, fine=10):
    """(K+1, 8) states under piecewise-constant commands (K,), autopilot every Δt/2."""
    kp_h, kp_u = M66 * 1.5**2, 2 * 1.0 * M11 - D_U
    kd_h, ki_h, ki_u = 2 * 1.5 * M66 - D_R, kp_h * 0.15, kp_u * 0.1
    y = np.zeros(8)
    psi_d = r_d = z_u = z_h = u_d = 0.0
    out = [y]
    h = dt / 2
    for u_c, psi_c in zip(speed_cmd, heading_cmd, strict=True):
        for _ in range(2):
            a_d = np.clip(wrap_np(psi_c - psi_d) - 2 * r_d, -0.5, 0.5)
            e_psi = wrap_np(psi_d - y[2])
            tau_n = M66 * a_d + D_R * (r_d + 10 * abs(r_d) * r_d)
            tau_n += kp_h * e_psi + kd_h * (r_d - y[5]) + ki_h * z_h
            du_d = np.clip((u_c - u_d) / h, -0.5, 0.5)
            e_u = u_d - y[3]
            tau_x = M11 * du_d + D_U * u_d + kp_u * e_u + ki_u * z_u
            u_d += h * du_d
            dt_ = np.clip(tau_n / (2 * YP), -(T_MAX - T_MIN) / 2, (T_MAX - T_MIN) / 2)
            mean = np.clip(tau_x / 2, T_MIN + abs(dt_), T_MAX - abs(dt_))
            th = np.array([mean - dt_, mean + dt_])
            n_cmd = np.sign(th) * np.sqrt(np.abs(th) / np.where(th > 0, KP, KN))
            z_h += h * (e_psi + (2 * YP * dt_ - tau_n) / ki_h)
            z_u += h * (e_u + (2 * mean - tau_x) / ki_u)
            psi_d, r_d = psi_d + h * r_d, np.clip(r_d + h * a_d, -r_max, r_max)
            y = np_rk4(y, n_cmd, np.zeros(2), h, fine)
        out.append(y)
    return np.array(out)


# ---------------------------------------------------------------- package runs
def scenario(dt=0.1, current=(0.0, 0.0), r_max=0.3):
    return types.SimpleNamespace(
        dt=jnp.asarray(dt),
        current=jnp.asarray(current),
        yaw_rate_max=jnp.asarray(r_max),
    )


def run(speed_cmd, heading_cmd, dt=0.1, current=(0.0, 0.0), model="3dof"):
    """Package closed loop from rest at heading 0: (K+1,) UsvState stack."""
    sc = scenario(dt, current)

    def step(s, cmd):
        n = usv_step(model, s, cmd[0], cmd[1], sc)
        return n, n

    cmds = jnp.stack([jnp.asarray(speed_cmd), jnp.asarray(heading_cmd)], -1)
    s0 = usv_at_rest(jnp.zeros(3), jnp.asarray(0.0))
    _, traj = jax.jit(lambda s0, c: jax.lax.scan(step, s0, c))(s0, cmds)
    return jax.tree.map(lambda a, b: np.concatenate([np.asarray(a)[None], b]), s0, traj)


def test_constants_match_the_reference():
    o = usv3dof.OTTER
    assert o["m11"] == pytest.approx(M11) and o["m22"] == pytest.approx(M22)
    assert o["m66"] == pytest.approx(M66) and o["m26"] == pytest.approx(M26)
    assert o["d_u"] == pytest.approx(D_U) and o["thrust_max"] == pytest.approx(T_MAX)
    assert DOF3_SUBSTEPS == 2


def test_steady_speed_at_full_thrust():
    """Both propellers at n_max: u → 2T_max/d_u = U_max = 6 kn (the source's design)."""
    k = 400
    traj = run(np.full(k, 5.0), np.zeros(k))
    assert traj.surge[-1] == pytest.approx(6 * 0.5144, abs=1e-4)
    assert np.all(np.abs(traj.dof3.shaft) <= usv3dof.OTTER["shaft_max"] * (1 + 1e-9))


def _circle(ys):
    """Advance (m along the initial heading at Δψ = 90°), tactical diameter (m, lateral
    offset at Δψ = 180°), from a (K, ≥3) state history starting at ψ = 0."""
    psi = np.unwrap(ys[:, 2])
    turn = np.abs(psi - psi[0])
    i90, i180 = np.argmax(turn >= np.pi / 2), np.argmax(turn >= np.pi)
    return ys[i90, 0], abs(ys[i180, 1])


@pytest.mark.slow
def test_turning_circle_against_numpy():
    """Open-loop turn (port n_max, starboard 60 rad/s) after a straight run at full
    thrust: advance and tactical diameter within 0.5 % of the NumPy integration."""
    h, k_straight, k_turn = 0.05, 600, 1200
    n_max = usv3dof.OTTER["shaft_max"]
    cmds = [np.array([n_max, n_max])] * k_straight + [np.array([n_max, 60.0])] * k_turn
    y = jnp.zeros(8)
    ys_j = []
    step = jax.jit(lambda y, c: usv3dof.rk4(y, c, jnp.zeros(2), h))
    for c in cmds:
        y = step(y, jnp.asarray(c))
        ys_j.append(np.asarray(y))
    y = np.zeros(8)
    ys_n = []
    for c in cmds:
        y = np_rk4(y, c, np.zeros(2), h, 10)
        ys_n.append(y)
    ys_j, ys_n = np.array(ys_j)[k_straight:], np.array(ys_n)[k_straight:]
    for ys in (ys_j, ys_n):
        ys[:, :2] -= ys[0, :2]
    adv_j, tac_j = _circle(ys_j)
    adv_n, tac_n = _circle(ys_n)
    assert adv_j == pytest.approx(adv_n, rel=5e-3)
    assert tac_j == pytest.approx(tac_n, rel=5e-3)
    # a turn to starboard (port thrust > starboard) lowers ψ (docs/method.md §1)
    assert np.unwrap(ys_j[:, 2])[-1] < -np.pi
    assert 2.0 < tac_j < 40.0  # a small craft's circle: a few to tens of lengths


def test_speed_step_response():
    """0 → 1.3 m/s: within 0.01 m/s of NumPy throughout; overshoot ≤ 5 %; within 2 %
    after 10 s."""
    k = 300
    speed, heading = np.full(k, 1.3), np.zeros(k)
    traj = run(speed, heading)
    ref = np_closed_loop(speed, heading, 0.1)
    assert np.max(np.abs(traj.surge - ref[:, 3])) < 0.01
    assert traj.surge.max() <= 1.3 * 1.05
    assert np.all(np.abs(traj.surge[100:] - 1.3) <= 0.02 * 1.3)


def test_heading_step_response():
    """0 → 90° at 1.3 m/s: within 0.5° of NumPy; overshoot ≤ 2°; within 1° after 15 s;
    |r| ≤ r_max + 0.035 rad/s (the reference is rate-limited to r_max = 0.3)."""
    k = 400
    speed, heading = np.full(k, 1.3), np.r_[np.zeros(100), np.full(k - 100, np.pi / 2)]
    traj = run(speed, heading)
    ref = np_closed_loop(speed, heading, 0.1)
    psi = np.unwrap(traj.heading)
    assert np.max(np.abs(psi - np.unwrap(ref[:, 2]))) < np.radians(0.5)
    assert psi.max() <= np.pi / 2 + np.radians(2)
    assert np.all(np.abs(psi[250:] - np.pi / 2) <= np.radians(1))
    assert np.max(np.abs(traj.dof3.nu[:, 2])) <= 0.3 + 0.035
    assert np.max(np.abs(traj.dof3.yaw_rate_ref)) <= 0.3 + 1e-12


def test_free_vessel_loses_energy():
    """Propellers stopped, ν_r(0) = (2, 0.5, 0.3): ½ν_rᵀMν_r never increases."""
    y = jnp.array([0, 0, 0, 2.0, 0.5, 0.3, 0, 0])
    step = jax.jit(lambda y: usv3dof.rk4(y, jnp.zeros(2), jnp.zeros(2), 0.05))
    energy = [float(usv3dof.kinetic_energy(y[3:6]))]
    for _ in range(600):
        y = step(y)
        energy.append(float(usv3dof.kinetic_energy(y[3:6])))
    energy = np.array(energy)
    assert np.all(np.diff(energy) <= 1e-12)
    assert energy[-1] < 1e-3 * energy[0]


def test_time_step_convergence():
    """Zig-zag ±40° every 10 s at 1.3 m/s for 40 s: Δt = 0.1 s and Δt/4 agree within
    0.3 m in position and 1° in heading."""
    t = np.arange(400) * 0.1
    heading = np.where((t // 10) % 2 == 0, 0.7, -0.7)
    coarse = run(np.full(400, 1.3), heading, dt=0.1)
    fine = run(np.full(1600, 1.3), np.repeat(heading, 4), dt=0.025)
    p_c, p_f = coarse.position[:, :2], fine.position[::4, :2]
    assert np.max(np.linalg.norm(p_c - p_f, axis=-1)) < 0.3
    d_psi = wrap_np(coarse.heading - fine.heading[::4])
    assert np.max(np.abs(d_psi)) < np.radians(1)


def _random_state(rng, n):
    """n random UsvStates (batched leaves) with |ν_r| and autopilot states in range."""
    f = lambda a: jnp.asarray(a, jnp.float64)  # noqa: E731
    dof3 = usv3dof.Dof3State(
        f(rng.uniform([-1, -1.5, -0.6], [3.2, 1.5, 0.6], (n, 3))),
        f(rng.uniform(-100, 100, (n, 2))),
        f(rng.uniform(-5, 5, n)),
        f(rng.uniform(-2, 2, n)),
        f(rng.uniform(-1, 1, n)),
        f(rng.uniform(-0.3, 0.3, n)),
        f(rng.uniform(0, 2, n)),
    )
    pos = f(np.c_[rng.uniform(-50, 50, (n, 2)), np.zeros(n)])
    return UsvState(
        pos, f(np.zeros((n, 2))), f(rng.uniform(-3, 3, n)), dof3.nu[:, 0], dof3
    )


def test_limits_on_random_states(rng):
    """Shaft speeds stay in [n_min, n_max], thrusts in [T_min, T_max], the allocated
    yaw moment within ±y_p(T_max − T_min), and the reference rate within ±r_max."""
    n = 2000
    states = _random_state(rng, n)
    speed = jnp.asarray(rng.uniform(-1, 5, n))
    heading = jnp.asarray(rng.uniform(-4, 4, n))
    sc = scenario()
    out = jax.jit(jax.vmap(lambda s, u, p: usv_step("3dof", s, u, p, sc)))(
        states, speed, heading
    )
    o = usv3dof.OTTER
    shaft = np.asarray(out.dof3.shaft)
    assert np.all((shaft >= o["shaft_min"] - 1e-9) & (shaft <= o["shaft_max"] + 1e-9))
    assert np.all(np.abs(np.asarray(out.dof3.yaw_rate_ref)) <= 0.3 + 1e-12)
    tau_x = jnp.asarray(rng.uniform(-1e3, 1e3, n))
    tau_n = jnp.asarray(rng.uniform(-500, 500, n))
    cmd, tx, tn = jax.vmap(autopilot.allocate)(tau_x, tau_n)
    th = np.asarray(jax.vmap(usv3dof.thrust)(cmd))
    assert np.all((th >= o["thrust_min"] - 1e-9) & (th <= o["thrust_max"] + 1e-9))
    assert np.all(np.abs(np.asarray(tn)) <= usv3dof.YAW_MOMENT_MAX + 1e-9)
    assert np.allclose(np.asarray(tx), th.sum(-1)) and np.all(np.isfinite(th))


def test_ground_speed_never_exceeds_the_proof_bound(rng):
    """512 runs × 1,500 steps of random piecewise-constant commands (speed 0–5 m/s, any
    heading, switched every 1–20 s) and currents ≤ 0.5 m/s: ‖v_ground − current‖ stays
    ≤ the bound the proof uses for model 3dof (float64)."""
    n, k = 512, 1500
    seg = rng.integers(10, 200, (n, k)).cumsum(-1)
    pick = np.minimum(np.searchsorted(seg[0], np.arange(k)), k - 1)
    speeds = rng.uniform(0, 5, (n, k))[:, pick]
    headings = rng.uniform(-np.pi, np.pi, (n, k))[:, pick]
    currents = rng.uniform(-0.35, 0.35, (n, 2))

    def one(speed, heading, current):
        sc = scenario(current=current)

        def step(s, cmd):
            nxt = usv_step("3dof", s, cmd[0], cmd[1], sc)
            return nxt, jnp.linalg.norm(nxt.velocity - current)

        s0 = usv_at_rest(jnp.zeros(3), jnp.asarray(0.0))
        return jax.lax.scan(step, s0, jnp.stack([speed, heading], -1))[1].max()

    fast = jax.jit(jax.vmap(one))(
        jnp.asarray(speeds), jnp.asarray(headings), jnp.asarray(currents)
    )
    bound = float(proof_speed_bound(scenario(), Params(), "3dof"))
    assert bound == pytest.approx(usv3dof.SPEED_BOUND)
    assert float(fast.max()) <= bound
    assert float(fast.max()) > 3.0  # the runs do reach full speed


@pytest.mark.parametrize("model", ["kinematic", "first-order"])
def test_other_models_unchanged(model, rng):
    """kinematic / first-order: the pre-3-DOF formulas, bit for bit; dof3 untouched."""
    sc = types.SimpleNamespace(
        dt=jnp.asarray(0.1),
        current=jnp.asarray([0.1, -0.2]),
        surge_time_constant=jnp.asarray(2.0),
        heading_time_constant=jnp.asarray(1.5),
        yaw_rate_max=jnp.asarray(0.3),
    )
    states = _random_state(rng, 64)
    speed = jnp.asarray(rng.uniform(0, 2, 64))
    heading = jnp.asarray(rng.uniform(-4, 4, 64))
    out = jax.vmap(lambda s, u, p: usv_step(model, s, u, p, sc))(states, speed, heading)
    if model == "kinematic":
        surge, psi = speed, heading
    else:  # the formulas of vehicles.usv_step before the 3-DOF model
        surge = states.surge + 0.1 * (speed - states.surge) / 2.0
        rate = jnp.clip(wrap(heading - states.heading) / 1.5, -0.3, 0.3)
        psi = wrap(states.heading + 0.1 * rate)
    assert np.array_equal(np.asarray(out.heading), np.asarray(psi))
    vel = surge[:, None] * jnp.stack([jnp.cos(psi), jnp.sin(psi)], -1) + sc.current
    assert np.array_equal(np.asarray(out.surge), np.asarray(surge))
    assert np.array_equal(np.asarray(out.velocity), np.asarray(vel))
    jax.tree.map(
        lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
        out.dof3,
        states.dof3,
    )
