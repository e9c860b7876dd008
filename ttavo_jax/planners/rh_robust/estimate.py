"""rh-robust's estimators: obstacle tracking, the USV's own model, the current.

Everything here runs on what a real USV has (docs/rh_search.md, "rh-robust"):

* :func:`kalman_step` — one constant-velocity Kalman filter per obstacle slot, on the
  observed (noisy) position and velocity, with the sensor's noise levels as planner
  parameters (a tracking sensor's data sheet gives them);
* :func:`model_step` — the USV's own first-order surge / heading model (its model
  class and time constants are planner parameters), driven by the planner's own
  commands: dead reckoning of the water-relative velocity;
* :func:`current_step` — the current as the observed ground velocity minus that
  water-relative velocity, low-pass filtered.

One scenario per call; the filter's arrays carry the obstacle slots N.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, unit, wrap

CURRENT_TIME_S = 3.0  # s, low-pass time constant of the current estimate
CURRENT_MAX = 0.6  # m/s, bound on the current estimate


def cv_matrices(dt: ArrayLike, accel_std: ArrayLike, dtype) -> tuple[jax.Array, ...]:
    """Transition F (4, 4) and process noise Q (4, 4) of the CV model over ``dt`` s.

    State (x, y, v_x, v_y) [m, m, m/s, m/s]; white acceleration of spectral density
    ``accel_std``² (m²/s³) on each axis (the discrete white-noise-acceleration model).
    """
    dt = jnp.asarray(dt, dtype)
    eye = jnp.eye(2, dtype=dtype)
    zero = jnp.zeros((2, 2), dtype)
    f = jnp.block([[eye, dt * eye], [zero, eye]])
    q = jnp.asarray(accel_std, dtype) ** 2
    q = jnp.block([[dt**3 / 3 * eye, dt**2 / 2 * eye], [dt**2 / 2 * eye, dt * eye]]) * q
    return f, q


def measurement_noise(position_std: ArrayLike, velocity_std: ArrayLike, dtype):
    """R (4, 4): diag(σ_p², σ_p², σ_v², σ_v²) [m², m², m²/s², m²/s²]."""
    sp = jnp.maximum(jnp.asarray(position_std, dtype), 1e-3)
    sv = jnp.maximum(jnp.asarray(velocity_std, dtype), 1e-3)
    return jnp.diag(jnp.stack([sp, sp, sv, sv]) ** 2)


def kalman_init(z: jax.Array, r: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The filter at the first observation: x = z (N, 4), P = R (N, 4, 4)."""
    return z, jnp.broadcast_to(r, z.shape[:-1] + (4, 4))


def kalman_step(
    x: jax.Array,
    p: jax.Array,
    z: jax.Array,
    f: jax.Array,
    q: jax.Array,
    r: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Predict over Δt with (F, Q), then update with the measurement z = x + noise.

    Args:
        x: (N, 4) state estimates at the previous step.
        p: (N, 4, 4) their covariances.
        z: (N, 4) observed (x, y, v_x, v_y) of this step (H = I).
        f, q, r: (4, 4) transition, process and measurement noise.

    Returns:
        (x (N, 4), P (N, 4, 4)) after the update (Joseph form, symmetrised).
    """
    xp = x @ f.T
    pp = f @ p @ f.T + q
    s = pp + r
    gain = jnp.swapaxes(jnp.linalg.solve(s, pp), -1, -2)  # P S⁻¹ (S, P symmetric)
    innov = z - xp
    xn = xp + jnp.einsum("nij,nj->ni", gain, innov)
    eye = jnp.eye(4, dtype=x.dtype)
    a = eye - gain
    pn = a @ pp @ jnp.swapaxes(a, -1, -2) + gain @ r @ jnp.swapaxes(gain, -1, -2)
    return xn, 0.5 * (pn + jnp.swapaxes(pn, -1, -2))


def model_step(
    surge: jax.Array,
    heading: jax.Array,
    speed_cmd: jax.Array,
    heading_cmd: jax.Array,
    dt: ArrayLike,
    surge_time_s: ArrayLike,
    heading_time_s: ArrayLike,
    yaw_rate_max: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """The USV's first-order model over ``dt`` s (explicit Euler, as the vehicle).

    u̇ = (u_cmd − u)/T_u, ψ̇ = sat_{±r_max}(wrap(ψ_cmd − ψ)/T_ψ); a time constant of 0
    is the kinematic model (u = u_cmd, ψ = ψ_cmd, no rate limit). Returns (surge ()
    m/s, heading () rad).
    """
    a_u = jnp.minimum(1.0, dt / jnp.maximum(surge_time_s, 1e-6))
    a_u = jnp.where(surge_time_s > 0, a_u, 1.0)
    surge = surge + a_u * (speed_cmd - surge)
    err = wrap(heading_cmd - heading)
    rate = err / jnp.maximum(heading_time_s, 1e-6)
    rate = jnp.clip(rate, -yaw_rate_max, yaw_rate_max)
    step = jnp.where(heading_time_s > 0, dt * rate, err)
    return surge, wrap(heading + step)


def current_step(
    current: jax.Array,
    usv_velocity: jax.Array,
    surge: jax.Array,
    heading: jax.Array,
    dt: ArrayLike,
) -> jax.Array:
    """(2,) m/s, the current estimate after this step's observation.

    The observed ground velocity minus the modelled water-relative velocity
    u·(cos ψ, sin ψ), low-passed with ``CURRENT_TIME_S`` and bounded by
    ``CURRENT_MAX``.
    """
    seen = usv_velocity - surge * unit(heading)
    gain = jnp.minimum(1.0, dt / CURRENT_TIME_S)
    current = current + gain * (seen - current)
    norm = safe_norm(current)
    return current * jnp.minimum(1.0, CURRENT_MAX / jnp.maximum(norm, 1e-9))
