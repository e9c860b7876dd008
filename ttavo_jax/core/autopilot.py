"""Autopilot of the 3-DOF USV: speed and heading commands → two propeller commands.

docs/method.md §5 "Autopilot". Sampled at every integration sub-step h:

* heading: a reference filter (second order, natural frequency ω_d, damping ζ_d; its
  acceleration clipped to ±a_max and its rate to ±r_max) turns ψ_cmd into (ψ_d, r_d,
  a_d); a PID with model feedforward, τ_N = m_r a_d + d_r(r_d + 10|r_d|r_d)
  + K_p e_ψ + K_d(r_d − r) + K_i ∫e_ψ, e_ψ = wrap(ψ_d − ψ), gains by pole placement
  on m_r ṙ + d_r r = τ_N (Fossen 2021, §15.3: K_p = m_r ω², K_d = 2ζωm_r − d_r,
  K_i = K_p ω/10);
* surge: a reference u_d that follows u_cmd with its acceleration u̇_d limited to
  ±a_u,max; feedforward from the mass and the damping plus a PI, τ_X = m_u u̇_d
  + d_u u_d + K_pu e_u + K_iu ∫e_u, e_u = u_d − u_r (K_pu = 2ζ_uω_u m_u − d_u,
  K_iu = K_pu ω_u/10);
* allocation with yaw priority: the differential thrust ΔT = τ_N/(2y_p) first, then
  the mean thrust within what is left of [T_min, T_max]; shaft speed
  n = sign(T)√(|T|/k).

Both integrators use back-calculation anti-windup: ∫ grows by h·(e + (τ_applied −
τ_requested)/(K_i T_aw)), so it stops growing once the allocation saturates.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ttavo_jax.core.geometry import wrap
from ttavo_jax.core.usv3dof import K_NEG, K_POS, OTTER, QUADRATIC_YAW, Y_PONTOON


class AutopilotGains(NamedTuple):
    """Autopilot settings (docs/method.md §5 "Autopilot"; SI units).

    Attributes:
        heading_wn, heading_zeta: rad/s, –, the heading PID's closed-loop poles.
        ref_wn, ref_zeta: rad/s, –, the heading reference filter.
        ref_accel_max: rad/s², the reference's yaw-acceleration limit (its yaw-rate
            limit is the scenario's ``yaw_rate_max``).
        speed_wn, speed_zeta: rad/s, –, the surge PI's closed-loop poles.
        speed_accel_max: m/s², the surge reference's acceleration limit.
        windup_time: s, T_aw of the back-calculation anti-windup.
    """

    heading_wn: float = 1.5
    heading_zeta: float = 1.0
    ref_wn: float = 1.0
    ref_zeta: float = 1.0
    ref_accel_max: float = 0.5
    speed_wn: float = 1.0
    speed_zeta: float = 1.0
    speed_accel_max: float = 0.5
    windup_time: float = 1.0


GAINS = AutopilotGains()


def pid_gains(g: AutopilotGains = GAINS) -> dict[str, float]:
    """The PID / PI gains by pole placement (SI: N·m/rad, N·m·s/rad, N/m·s, …)."""
    m_r, d_r = OTTER["m66"], OTTER["d_r"]
    m_u, d_u = OTTER["m11"], OTTER["d_u"]
    kp = m_r * g.heading_wn**2
    gains = dict(
        heading_kp=kp,
        heading_kd=2 * g.heading_zeta * g.heading_wn * m_r - d_r,
        heading_ki=kp * g.heading_wn / 10,
        speed_kp=2 * g.speed_zeta * g.speed_wn * m_u - d_u,
        speed_ki=(2 * g.speed_zeta * g.speed_wn * m_u - d_u) * g.speed_wn / 10,
    )
    return {k: float(v) for k, v in gains.items()}


class Reference(NamedTuple):
    """Heading reference at the start of a sub-step: ψ_d (rad), r_d (rad/s), a_d."""

    psi: jax.Array
    rate: jax.Array
    accel: jax.Array


def reference_step(psi_d, r_d, psi_cmd, r_max, h, g: AutopilotGains = GAINS):
    """Reference filter: (this sub-step's :class:`Reference`, ψ_d and r_d after h).

    a_d = clip(ω_d² wrap(ψ_cmd − ψ_d) − 2ζ_dω_d r_d, ±a_max); Euler: ψ_d += h r_d,
    r_d = clip(r_d + h a_d, ±r_max).
    """
    err = wrap(psi_cmd - psi_d)
    accel = g.ref_wn**2 * err - 2 * g.ref_zeta * g.ref_wn * r_d
    accel = jnp.clip(accel, -g.ref_accel_max, g.ref_accel_max)
    next_rate = jnp.clip(r_d + h * accel, -r_max, r_max)
    return Reference(psi_d, r_d, accel), psi_d + h * r_d, next_rate


def speed_reference_step(u_d, speed_cmd, h, g: AutopilotGains = GAINS):
    """Surge reference: (u_d, u̇_d) of this sub-step and u_d after h (rate-limited)."""
    accel = jnp.clip((speed_cmd - u_d) / h, -g.speed_accel_max, g.speed_accel_max)
    return (u_d, accel), u_d + h * accel


def allocate(tau_x, tau_n) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Yaw-priority allocation: (shaft commands (2,) rad/s, applied τ_X N, τ_N N·m)."""
    t_max, t_min = OTTER["thrust_max"], OTTER["thrust_min"]
    half_span = 0.5 * (t_max - t_min)
    diff = jnp.clip(tau_n / (2 * Y_PONTOON), -half_span, half_span)
    mean = jnp.clip(0.5 * tau_x, t_min + jnp.abs(diff), t_max - jnp.abs(diff))
    thrusts = jnp.stack([mean - diff, mean + diff])  # port, starboard
    k = jnp.where(thrusts > 0, K_POS, K_NEG)
    mag = jnp.abs(thrusts) / k
    root = jnp.where(mag > 0, jnp.sqrt(jnp.where(mag > 0, mag, 1.0)), 0.0)
    return jnp.sign(thrusts) * root, 2 * mean, 2 * Y_PONTOON * diff


class Command(NamedTuple):
    """One autopilot sample: shaft commands (2,) rad/s and the integrators after h."""

    shaft: jax.Array
    speed_integral: jax.Array
    heading_integral: jax.Array


def control(nu, psi, ref: Reference, speed_ref, speed_int, heading_int, h,
            g: AutopilotGains = GAINS) -> Command:  # fmt: skip
    """Surge PI + heading PID + allocation for one sub-step (module docstring).

    Args:
        nu: (3,) water-relative body velocity (u_r, v_r, r).
        psi: () rad, heading. ref: the heading reference at this sample.
        speed_ref: (u_d m/s, u̇_d m/s²), the surge reference at this sample.
        speed_int, heading_int: () the integrators. h: () s, the sample period.
    """
    k = pid_gains(g)
    m_r, d_r, d_u = OTTER["m66"], OTTER["d_r"], OTTER["d_u"]
    e_psi = wrap(ref.psi - psi)
    quad = QUADRATIC_YAW * jnp.abs(ref.rate) * ref.rate
    ff_n = m_r * ref.accel + d_r * (ref.rate + quad)
    tau_n = (
        ff_n
        + k["heading_kp"] * e_psi
        + k["heading_kd"] * (ref.rate - nu[2])
        + k["heading_ki"] * heading_int
    )
    u_d, du_d = speed_ref
    e_u = u_d - nu[0]
    tau_x = OTTER["m11"] * du_d + d_u * u_d
    tau_x = tau_x + k["speed_kp"] * e_u + k["speed_ki"] * speed_int
    shaft, tau_x_applied, tau_n_applied = allocate(tau_x, tau_n)
    aw_n = (tau_n_applied - tau_n) / (k["heading_ki"] * g.windup_time)
    aw_x = (tau_x_applied - tau_x) / (k["speed_ki"] * g.windup_time)
    return Command(
        shaft, speed_int + h * (e_u + aw_x), heading_int + h * (e_psi + aw_n)
    )
