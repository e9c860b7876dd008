"""Finite-horizon velocity obstacle against D_obs ⊕ B(r_disc).

Eq. vo, docs/method.md §2.

A candidate v is forbidden by obstacle i iff the relative segment
r(τ) = r0 + τ(v − v_obs), τ ∈ [0, T_h], comes within r_disc of the ellipse D_obs. The
clearance min_τ dist(r(τ), D_obs) − r_disc is computed per candidate in closed form,
except for one point–ellipse distance at the horizon end-point:

* does the segment enter the ellipse? In the ellipse's normalised frame the segment is
  q0 + τ q1 and min_τ |q0 + τ q1| is a clamped quadratic (exact);
* otherwise dist(r(τ), D_obs) is convex in τ. Its unconstrained minimiser on the line
  is the foot of the tangent point x* = ±(a² n_x, b² n_y)/h(n) whose normal n is
  perpendicular to the line, with distance |n·r0| − h(n), h(n) = √(a²n_x² + b²n_y²)
  the support function (exact). If that foot is outside [0, T_h] the minimum is at an
  end-point: τ = 0 (one distance per obstacle) or τ = T_h (Newton, one per candidate).

A candidate is marked forbidden when its clearance is ≤ ``Config.vo_margin`` (0.01 m),
inside the band of docs/method.md §2, so the end-point's Newton round-off cannot flip a
decision outside the band. If r0 is already inside D̄ every candidate is forbidden (the
τ = 0 term).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import (
    ellipse_foot,
    ellipse_signed_distance,
    endpoint_bounds,
    obstacle_semi_axes,
    safe_norm,
    safe_sqrt,
    to_body,
    unit,
)
from ttavo_jax.core.types import Config, Obstacles, Params


def segment_terms_xy(
    r0x: ArrayLike,
    r0y: ArrayLike,
    wx: ArrayLike,
    wy: ArrayLike,
    horizon: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    sd0: ArrayLike,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """The closed-form part of :func:`segment_clearance_xy` (all broadcast together).

    Returns:
        (enters (…) bool, inside_value (…) m, near_value (…) m, end-point x (…) m,
        end-point y (…) m): when the segment enters D_obs the clearance is
        inside_value − radius; otherwise it is min(near_value, sd(end-point)) − radius,
        near_value = min(sd0, the line's interior minimum).
    """
    r0x, r0y, wx, wy = (jnp.asarray(v) for v in (r0x, r0y, wx, wy))
    q0x, q0y, q1x, q1y = r0x / a, r0y / b, wx / a, wy / b
    qa = q1x * q1x + q1y * q1y
    qb = q0x * q1x + q0y * q1y
    qa_ok = qa > 0
    tau_c = jnp.where(qa_ok, -qb / jnp.where(qa_ok, qa, 1.0), 0.0)
    tau_c = jnp.clip(tau_c, 0.0, horizon)
    qx, qy = q0x + tau_c * q1x, q0y + tau_c * q1y
    rho_sq = qx * qx + qy * qy
    rho_min = safe_sqrt(rho_sq)
    enters = rho_min <= 1.0  # touching counts: clearance −radius
    inside_value = (rho_min - 1.0) * jnp.minimum(a, b)

    speed_sq = wx * wx + wy * wy
    w_ok = speed_sq > 0
    speed = jnp.sqrt(jnp.where(w_ok, speed_sq, 1.0))
    nx, ny = -wy / speed, wx / speed
    s = nx * r0x + ny * r0y
    support = jnp.sqrt(jnp.maximum((a * nx) ** 2 + (b * ny) ** 2, 1e-30))
    line_dist = jnp.abs(s) - support
    sign = jnp.where(s < 0, -1.0, 1.0) / support
    tx, ty = sign * a * a * nx, sign * b * b * ny
    tau_star = ((tx - r0x) * wx + (ty - r0y) * wy) / jnp.where(w_ok, speed_sq, 1.0)
    # The line misses or touches D_obs (line_dist ≥ 0, up to round-off: a grazing
    # path must not fall through to the end-points) and its closest point is inside
    # the horizon.
    touch_tol = 1e-5 * (jnp.abs(s) + support)
    interior = w_ok & (line_dist >= -touch_tol) & (tau_star > 0) & (tau_star < horizon)
    near_value = jnp.minimum(
        sd0, jnp.where(interior, jnp.maximum(line_dist, 0.0), jnp.inf)
    )
    return enters, inside_value, near_value, r0x + horizon * wx, r0y + horizon * wy


def segment_clearance_xy(
    r0x: ArrayLike,
    r0y: ArrayLike,
    wx: ArrayLike,
    wy: ArrayLike,
    horizon: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    radius: ArrayLike,
    sd0: ArrayLike,
    iterations: int = 3,
    bisections: int = 5,
) -> jax.Array:
    """:func:`segment_clearance` on separate components (all broadcast together)."""
    enters, inside_value, near_value, ex, ey = segment_terms_xy(
        r0x, r0y, wx, wy, horizon, a, b, sd0
    )
    sd_end = ellipse_foot(ex, ey, a, b, iterations, bisections)[0]
    outside_value = jnp.minimum(near_value, sd_end)
    return jnp.where(enters, inside_value, outside_value) - radius


def segment_clearance(
    r0: ArrayLike,
    rel_velocity: ArrayLike,
    horizon: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    radius: ArrayLike,
    sd0: ArrayLike,
    iterations: int = 3,
    bisections: int = 5,
) -> jax.Array:
    """Minimum clearance of the relative segment from the expanded domain D̄.

    Args:
        r0: (2,) m, p_USV,xy − p_obs,xy in the obstacle frame.
        rel_velocity: (…, 2) m/s, v − v_obs in the obstacle frame.
        horizon: () s, T_h.
        a, b: () m, semi-axes of D_obs.
        radius: () m, r_disc of the Minkowski-summed disc.
        sd0: () m, signed distance of r0 to D_obs (computed once per obstacle).
        iterations, bisections: static steps of the end-point distance
            (:func:`ellipse_foot`).

    Returns:
        (…) m, min_{τ∈[0,T_h]} dist(r(τ), D_obs) − radius when the segment stays
        outside D_obs: closed form, except when the minimum is at the horizon
        end-point, whose distance has the accuracy of ``iterations``/``bisections``
        (< 1e-3 m at the defaults, round-off with ``ellipse_foot``'s defaults). When
        the segment touches or enters D_obs, a negative upper bound
        (ρ_min − 1)·min(a, b) − radius, ρ_min ≤ 1 its minimum normalised radius.
    """
    r0, w = jnp.asarray(r0), jnp.asarray(rel_velocity)
    return segment_clearance_xy(
        r0[..., 0],
        r0[..., 1],
        w[..., 0],
        w[..., 1],
        horizon,
        a,
        b,
        radius,
        sd0,
        iterations,
        bisections,
    )


def candidate_headings(
    config: Config, params: Params, heading_nom: ArrayLike
) -> jax.Array:
    """(n_h,) rad, ψ_j = ψ_nom − j·Δψ_res (docs/method.md §3, step 2).

    j = 0..N_ψ−1 (starboard), or j = −(N_ψ−1)..N_ψ−1 (``heading_side="both"``).
    """
    steps = fan_steps(config)
    return heading_nom - steps * jnp.deg2rad(params.heading_resolution_deg)


def fan_steps(config: Config) -> jax.Array:
    """(n_h,) int32, the j of :func:`candidate_headings`."""
    n = config.heading_samples
    if config.heading_side == "starboard":
        return jnp.arange(n, dtype=jnp.int32)
    return jnp.arange(-(n - 1), n, dtype=jnp.int32)


def candidate_speeds(config: Config, params: Params) -> jax.Array:
    """(n_u,) m/s, u_k = linspace(u_min, u_max, N_u) (docs/method.md §3, step 2)."""
    dtype = jnp.result_type(params.speed_min)
    if config.speed_samples > 1:
        frac = jnp.linspace(0.0, 1.0, config.speed_samples, dtype=dtype)
    else:
        frac = jnp.zeros(1, dtype)
    return params.speed_min + frac * (params.speed_max - params.speed_min)


def candidate_velocities(headings: ArrayLike, speeds: ArrayLike) -> jax.Array:
    """(n_h, n_u, 2) m/s, u_k (cos ψ_j, sin ψ_j)."""
    return unit(headings)[:, None, :] * jnp.asarray(speeds)[None, :, None]


def candidate_grid(
    config: Config, params: Params, heading_nom: ArrayLike
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Candidate headings (n_h,) rad, speeds (n_u,) m/s, velocities (n_h, n_u, 2)."""
    headings = candidate_headings(config, params, heading_nom)
    speeds = candidate_speeds(config, params)
    return headings, speeds, candidate_velocities(headings, speeds)


def obstacle_frames(
    obstacles: Obstacles, usv_xy: ArrayLike, iterations: int = 8
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Per obstacle: r0 in its frame (N, 2), semi-axes a, b (N,), sd(p_USV, D_obs)."""
    a, b = obstacle_semi_axes(obstacles.length, obstacles.beam)
    r0 = to_body(jnp.asarray(usv_xy) - obstacles.position[:, :2], obstacles.heading)
    sd0 = ellipse_signed_distance(r0, a, b, iterations)
    return r0, a, b, sd0


def risk_set(
    config: Config,
    params: Params,
    obstacles: Obstacles,
    usv_xy: ArrayLike,
    sd0: ArrayLike,
    r_disc: ArrayLike,
) -> jax.Array:
    """(N,) bool, I_risk (docs/method.md §2; ``risk_screening`` extension of §3)."""
    if config.risk_screening == "center":
        dist = safe_norm(obstacles.position[:, :2] - jnp.asarray(usv_xy))
        near = dist < params.risk_distance
    else:
        near = jnp.asarray(sd0) - r_disc < params.risk_distance
    return near & obstacles.active


def velocity_clearance(
    config: Config,
    params: Params,
    obstacles: Obstacles,
    r0: jax.Array,
    a: jax.Array,
    b: jax.Array,
    sd0: jax.Array,
    r_disc: jax.Array,
    velocities: ArrayLike,
) -> jax.Array:
    """(…, N) m, VO clearance of each velocity (…, 2) against each obstacle slot."""
    v = jnp.asarray(velocities)
    lead = v.shape[:-1]
    # Obstacles on the leading axis, candidates flat on the last one: XLA's CPU code
    # vectorises the innermost axis, which must not be the short obstacle axis.
    vx, vy = v[..., 0].reshape(1, -1), v[..., 1].reshape(1, -1)
    col = lambda x: jnp.asarray(x)[:, None]  # noqa: E731
    wx = vx - col(obstacles.velocity[:, 0])
    wy = vy - col(obstacles.velocity[:, 1])
    c, s = col(jnp.cos(obstacles.heading)), col(jnp.sin(obstacles.heading))
    clear = segment_clearance_xy(
        col(r0[:, 0]),
        col(r0[:, 1]),
        c * wx + s * wy,
        -s * wx + c * wy,
        params.horizon,
        col(a),
        col(b),
        col(r_disc),
        col(sd0),
        config.vo_newton_iterations,
        config.vo_bisections,
    )  # (N, M)
    return clear.T.reshape(lead + (clear.shape[0],))


SCREEN_SLACK = 1e-3  # m; > the error of the end-point distance at the defaults


def relative_velocity(
    vx: ArrayLike,
    vy: ArrayLike,
    obstacle_velocity: ArrayLike,
    obstacle_heading: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """(…) components of v − v_obs in the frame of one obstacle, as
    :func:`velocity_clearance` computes them (the same operations, the same bits)."""
    ov = jnp.asarray(obstacle_velocity)
    wx, wy = jnp.asarray(vx) - ov[0], jnp.asarray(vy) - ov[1]
    c, s = jnp.cos(obstacle_heading), jnp.sin(obstacle_heading)
    return c * wx + s * wy, -s * wx + c * wy


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PairGeometry:
    """One obstacle slot as one (scenario, obstacle) pair's VO needs it (leading axes:
    pairs, when batched)."""

    r0: jax.Array  # (2,) m, the USV in the obstacle frame
    a: jax.Array  # () m, semi-axes of D_obs
    b: jax.Array  # () m
    sd0: jax.Array  # () m, sd(p_USV, D_obs)
    r_disc: jax.Array  # () m
    velocity: jax.Array  # (2,) m/s, the obstacle's
    heading: jax.Array  # () rad, the obstacle's


def _pair_terms(params: Params, g: PairGeometry, vx: ArrayLike, vy: ArrayLike):
    wx, wy = relative_velocity(vx, vy, g.velocity, g.heading)
    return (
        wx,
        wy,
        segment_terms_xy(g.r0[0], g.r0[1], wx, wy, params.horizon, g.a, g.b, g.sd0),
    )


def screened_forbidden(
    config: Config, params: Params, g: PairGeometry, vx: ArrayLike, vy: ArrayLike
) -> tuple[jax.Array, jax.Array]:
    """V_obs of ONE obstacle without the end-point iteration, where bounds decide it.

    docs/method.md §2 (VO screening). Every term of :func:`segment_clearance_xy` but
    the end-point distance is computed as there (the same bits); the end-point
    distance is replaced by :func:`endpoint_bounds` widened by ``SCREEN_SLACK``
    (+ 1e-5 relative), which is larger than the iteration's error, so a candidate the
    bounds decide is decided as by ``clearance ≤ vo_margin``. The rest are flagged
    ``undecided``; the caller evaluates them with :func:`obstacle_forbidden`.

    Args:
        g: the obstacle slot; vx, vy: (…) m/s, the candidates' components.

    Returns:
        (forbidden (…) bool, valid where not undecided; undecided (…) bool).
    """
    _, _, (enters, inside_value, near_value, ex, ey) = _pair_terms(params, g, vx, vy)
    lower, upper = endpoint_bounds(ex, ey, g.a, g.b)
    slack = SCREEN_SLACK + 1e-5 * (jnp.abs(ex) + jnp.abs(ey))
    margin, r_disc = config.vo_margin, g.r_disc
    near = near_value - r_disc <= margin
    end_forbidden = upper + slack - r_disc <= margin
    end_clear = lower - slack - r_disc > margin
    forb = jnp.where(enters, inside_value - r_disc <= margin, near | end_forbidden)
    undecided = ~enters & ~near & ~end_forbidden & ~end_clear
    return forb, undecided


def obstacle_forbidden(
    config: Config, params: Params, g: PairGeometry, vx: ArrayLike, vy: ArrayLike
) -> tuple[jax.Array, jax.Array]:
    """(forbidden (…) bool, clearance (…) m) of ONE obstacle, as
    :func:`velocity_clearance` and :func:`forbidden` give them (arguments as
    :func:`screened_forbidden`)."""
    wx, wy, _ = _pair_terms(params, g, vx, vy)
    clear = segment_clearance_xy(
        g.r0[0],
        g.r0[1],
        wx,
        wy,
        params.horizon,
        g.a,
        g.b,
        g.r_disc,
        g.sd0,
        config.vo_newton_iterations,
        config.vo_bisections,
    )
    return clear <= config.vo_margin, clear


def screen_applies(config: Config) -> bool:
    """Whether :func:`screened_forbidden` may replace the iteration for ``config``:
    the end-point steps are at least the defaults (error < ``SCREEN_SLACK``) and no
    option needs the clearance values (``emergency = "max-clearance"``)."""
    return (
        config.vo_newton_iterations >= 3
        and config.vo_bisections >= 5
        and config.emergency != "max-clearance"
    )


def forbidden(config: Config, clearance: ArrayLike, in_risk: ArrayLike) -> jax.Array:
    """(…) bool, v ∈ V_forb = ∪_{i ∈ I_risk} V_obs,i, from clearances (…, N)."""
    return jnp.any((jnp.asarray(clearance) <= config.vo_margin) & in_risk, axis=-1)
