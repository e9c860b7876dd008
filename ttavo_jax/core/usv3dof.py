"""Otter-class 3-DOF maneuvering model: surge, sway and yaw of a small twin-hull USV.

docs/method.md §5 "The 3-DOF model". Body frame: x forward, y to port, z up (the
planar equations have the same form as Fossen's NED ones; only the sign of the yaw
moment of each propeller follows from the frame). With the water-relative body velocity
ν_r = (u_r, v_r, r) (a constant irrotational current, so C_RB, which depends on r
only, gives C_RB(ν)ν_r = C_RB(ν_r)ν_r):

    M ν̇_r + C_RB(ν_r)ν_r + C_A(ν_r)ν_r + D_l ν_r + d_q(ν_r) = τ(T_port, T_stbd),
    ṗ_xy = R(ψ)(u_r, v_r) + current,   ψ̇ = r,   ṅ = (n_cmd − n)/T_n,

M = M_RB + M_A (rigid body about the hull's origin with the CG at x_g, plus added mass),
d_q the quadratic damping (strip-theory cross-flow drag in sway and yaw, a quadratic yaw
term) and the two propellers' thrust T = k·n|n| with the shaft speed n saturated.

The vessel data are Fossen's Otter USV (Handbook of Marine Craft Hydrodynamics and
Motion Control, 2nd ed., 2021, and the Python Vehicle Simulator's ``otter.py``); each
number's source is in docs/method.md. Derived quantities are computed once here in
float64 and enter the kernels as Python floats (weakly typed: the state's dtype wins).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# ---- Published data (docs/method.md §5 "Vessel data" gives each source) -------------
G = 9.81  # m/s²
RHO = 1025.0  # kg/m³, hydrostatics
RHO_CROSSFLOW = 1026.0  # kg/m³, the cross-flow integral's density in the source
MASS_HULL = 55.0  # kg
MASS_PAYLOAD = 25.0  # kg
CG_HULL = (0.2, 0.0, -0.2)  # m, hull CG from the origin (midships, centreline)
R_PAYLOAD = (0.05, 0.0, -0.35)  # m, payload location
LENGTH = 2.0  # m
YAW_GYRATION = 0.25 * LENGTH  # m, R66
SWAY_TIME_CONSTANT = 1.0  # s, T_sway (defines Y_v)
YAW_TIME_CONSTANT = 1.0  # s, T_yaw (defines N_r)
DESIGN_SPEED = 6 * 0.5144  # m/s, U_max (defines X_u)
BEAM_PONTOON = 0.25  # m
Y_PONTOON = 0.395  # m, propeller lever arm (pontoon centreline)
CB_PONTOON = 0.4  # block coefficient
BOLLARD_FORWARD_KGF = 24.4  # kgf, both propellers, forward bollard pull
BOLLARD_REVERSE_KGF = 13.6  # kgf, both propellers, reverse bollard pull
K_POS = 0.02216 / 2  # N/(rad/s)², one propeller, positive thrust
K_NEG = 0.01289 / 2  # N/(rad/s)², one propeller, negative thrust
PROPELLER_TIME_CONSTANT = 0.1  # s, T_n
# Added mass as fractions (the source's "best practice"): X_u̇ = −0.1m, Y_v̇ = −1.5m,
# N_ṙ = −1.7 I_z (m the hull mass).
ADDED_SURGE, ADDED_SWAY, ADDED_YAW = 0.1, 1.5, 1.7
QUADRATIC_YAW = 10.0  # the source's nonlinear yaw damping: −10·D_r·|r|r
# Hoerner's 2-D cross-flow drag curve, the two points around B/(2T) of the Otter.
HOERNER_POINTS = ((0.5585, 1.0836), (0.6464, 0.9986))
CROSSFLOW_STRIPS = 20  # strips of L/20; the source sums n + 1 = 21 stations


def _derive() -> dict[str, float]:
    """Mass, damping, thrust limits and cross-flow coefficient (float64, SI)."""
    m = MASS_HULL + MASS_PAYLOAD
    rg = (MASS_HULL * np.array(CG_HULL) + MASS_PAYLOAD * np.array(R_PAYLOAD)) / m
    rp = np.array(R_PAYLOAD)
    # I_z about the origin as the source builds it: I_CG − m_hull S(r_g)² − m_p S(r_p)²
    iz_origin = (
        MASS_HULL * YAW_GYRATION**2
        + MASS_HULL * (rg[0] ** 2 + rg[1] ** 2)
        + MASS_PAYLOAD * (rp[0] ** 2 + rp[1] ** 2)
    )
    # M_RB = Hᵀ diag(m I, I_g) H adds m(x_g² + y_g²) to the yaw inertia.
    m_rb_yaw = iz_origin + m * (rg[0] ** 2 + rg[1] ** 2)
    a11, a22 = ADDED_SURGE * MASS_HULL, ADDED_SWAY * MASS_HULL  # −X_u̇, −Y_v̇
    a66 = ADDED_YAW * iz_origin
    m11, m22, m66, m26 = m + a11, m + a22, m_rb_yaw + a66, m * rg[0]
    t_max = 0.5 * BOLLARD_FORWARD_KGF * G  # N, one propeller
    t_min = -0.5 * BOLLARD_REVERSE_KGF * G
    draft = m / RHO / (2 * CB_PONTOON * BEAM_PONTOON * LENGTH)
    (x0, c0), (x1, c1) = HOERNER_POINTS
    ratio = BEAM_PONTOON / (2 * draft)
    cd = c0 + (ratio - x0) / (x1 - x0) * (c1 - c0)
    out = dict(
        mass=m,
        x_g=float(rg[0]),
        a11=a11,
        a22=a22,
        m11=m11,
        m22=m22,
        m66=m66,
        m26=m26,
        d_u=2 * t_max / DESIGN_SPEED,  # −X_u = 24.4 g / U_max
        d_v=m22 / SWAY_TIME_CONSTANT,  # −Y_v = M_22 / T_sway
        d_r=m66 / YAW_TIME_CONSTANT,  # −N_r = M_66 / T_yaw
        thrust_max=t_max,
        thrust_min=t_min,
        shaft_max=math.sqrt(t_max / K_POS),
        shaft_min=-math.sqrt(-t_min / K_NEG),
        draft=draft,
        crossflow=0.5 * RHO_CROSSFLOW * draft * cd * LENGTH / CROSSFLOW_STRIPS,
    )
    return {k: float(v) for k, v in out.items()}  # Python floats: weakly typed


OTTER = _derive()
YAW_MOMENT_MAX = Y_PONTOON * (OTTER["thrust_max"] - OTTER["thrust_min"])  # N·m


def speed_bound() -> float:
    """m/s, a bound on ‖(u_r, v_r)‖ of every run from rest (docs/avoidability.md).

    Power balance with E = ½ν_rᵀMν_r (C_RB, C_A skew, the quadratic damping
    dissipative): Ė ≤ P − ν_rᵀD_lν_r with P = T_port·(u_r − y_p r)
    + T_stbd·(u_r + y_p r) ≤ 2T_max·max(|u_r|, y_p|r|). So Ė < 0 wherever
    ν_rᵀD_lν_r > Q = 4T_max²·max(1/d_u, y_p²/d_r); on {ν_rᵀD_lν_r ≤ Q},
    ν_rᵀMν_r ≤ λ_max(D_l^−½ M D_l^−½)·Q =: 2E*, and
    E ≤ E* forever. Then u_r² + v_r² ≤ 2E*·λ_max(P M⁻¹ Pᵀ), P the (u, v) rows.
    """
    o = OTTER
    mass = np.array(
        [[o["m11"], 0, 0], [0, o["m22"], o["m26"]], [0, o["m26"], o["m66"]]]
    )
    d = np.array([o["d_u"], o["d_v"], o["d_r"]])
    q = 4 * o["thrust_max"] ** 2 * max(1 / d[0], Y_PONTOON**2 / d[2])
    scaled = mass / np.sqrt(np.outer(d, d))
    two_e = np.linalg.eigvalsh(scaled)[-1] * q
    inv_uv = np.linalg.inv(mass)[:2, :2]
    return float(math.sqrt(two_e * np.linalg.eigvalsh(inv_uv)[-1]))


SPEED_BOUND = speed_bound()


class Dof3State(NamedTuple):
    """The 3-DOF model's and the autopilot's state (all zero: at rest, on heading).

    Attributes:
        nu: (3,) water-relative body velocity (u_r m/s, v_r m/s, r rad/s).
        shaft: (2,) rad/s, propeller shaft speeds (port, starboard).
        speed_integral: () m, the surge PI's integral of the speed error.
        heading_integral: () rad·s, the heading PID's integral of the heading error.
        heading_offset: () rad, reference-filter heading minus the actual heading.
        yaw_rate_ref: () rad/s, reference-filter yaw rate r_d.
        speed_ref: () m/s, the acceleration-limited surge reference u_d.
    """

    nu: jax.Array
    shaft: jax.Array
    speed_integral: jax.Array
    heading_integral: jax.Array
    heading_offset: jax.Array
    yaw_rate_ref: jax.Array
    speed_ref: jax.Array

    @staticmethod
    def zeros(dtype) -> Dof3State:
        z = jnp.zeros((), dtype)
        return Dof3State(jnp.zeros(3, dtype), jnp.zeros(2, dtype), z, z, z, z, z)


def thrust(shaft: jax.Array) -> jax.Array:
    """(2,) N, propeller thrust k·n|n| of the saturated shaft speeds (2,) rad/s."""
    n = jnp.clip(shaft, OTTER["shaft_min"], OTTER["shaft_max"])
    return jnp.where(n > 0, K_POS, K_NEG) * n * jnp.abs(n)


def crossflow_drag(v: jax.Array, r: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Strip-theory cross-flow sway force (N) and yaw moment (N·m), both ≤ 0 in power.

    Y = −c Σ_i |v + x_i r|(v + x_i r), N = −c Σ_i x_i|v + x_i r|(v + x_i r) over the
    stations x_i = −L/2 + iL/20, i = 0..20 (c = ½ρ T C_d L/20).
    """
    x = jnp.linspace(-LENGTH / 2, LENGTH / 2, CROSSFLOW_STRIPS + 1).astype(v.dtype)
    w = v + x * r
    q = OTTER["crossflow"] * jnp.abs(w) * w
    return -jnp.sum(q), -jnp.sum(x * q)


def body_acceleration(nu: jax.Array, thrusts: jax.Array) -> jax.Array:
    """(3,) ν̇_r from ν_r (3,) and the thrusts (2,) N (port, starboard).

    τ = (T_p + T_s, 0, y_p(T_s − T_p)); C(ν_r)ν_r = C_RB(ν_r)ν_r = (−m v r − m x_g r²,
    m u r, m x_g u r). C_A is cancelled: in 3-DOF its only entries are the yaw
    couplings, whose Munk moment (a22 − a11)u v makes the Otter directionally unstable;
    the source's otter.py cancels them as its documented option for that
    (docs/method.md §5). C_RB stays skew-symmetric, so the power balance holds.
    """
    o = OTTER
    u, v, r = nu[0], nu[1], nu[2]
    m, xg = o["mass"], o["x_g"]
    cor_u = -m * v * r - m * xg * r * r
    cor_v = m * u * r
    cor_r = m * xg * u * r
    y_cf, n_cf = crossflow_drag(v, r)
    f_u = thrusts[0] + thrusts[1] - cor_u - o["d_u"] * u
    f_v = -cor_v - o["d_v"] * v + y_cf
    f_r = (
        Y_PONTOON * (thrusts[1] - thrusts[0])
        - cor_r
        - o["d_r"] * r
        - QUADRATIC_YAW * o["d_r"] * jnp.abs(r) * r
        + n_cf
    )
    det = o["m22"] * o["m66"] - o["m26"] ** 2
    return jnp.stack(
        [
            f_u / o["m11"],
            (o["m66"] * f_v - o["m26"] * f_r) / det,
            (o["m22"] * f_r - o["m26"] * f_v) / det,
        ]
    )


def derivative(y: jax.Array, shaft_cmd: jax.Array, current: jax.Array) -> jax.Array:
    """(8,) ẏ of y = (x, y m; ψ rad; u_r, v_r m/s; r rad/s; n_port, n_stbd rad/s).

    ``current``: (2,) m/s, world frame.
    """
    psi, nu, shaft = y[2], y[3:6], y[6:8]
    c, s = jnp.cos(psi), jnp.sin(psi)
    vx = c * nu[0] - s * nu[1] + current[0]
    vy = s * nu[0] + c * nu[1] + current[1]
    acc = body_acceleration(nu, thrust(shaft))
    shaft_dot = (shaft_cmd - shaft) / PROPELLER_TIME_CONSTANT
    return jnp.concatenate([jnp.stack([vx, vy, nu[2]]), acc, shaft_dot])


def rk4(y: jax.Array, shaft_cmd: jax.Array, current: jax.Array, h) -> jax.Array:
    """One classical Runge–Kutta step of length h (s), shaft command held."""
    k1 = derivative(y, shaft_cmd, current)
    k2 = derivative(y + 0.5 * h * k1, shaft_cmd, current)
    k3 = derivative(y + 0.5 * h * k2, shaft_cmd, current)
    k4 = derivative(y + h * k3, shaft_cmd, current)
    return y + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def kinetic_energy(nu: jax.Array) -> jax.Array:
    """() J, ½ν_rᵀMν_r."""
    o = OTTER
    u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
    return (
        0.5 * (o["m11"] * u * u + o["m22"] * v * v + o["m66"] * r * r)
        + o["m26"] * v * r
    )
