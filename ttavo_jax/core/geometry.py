"""Planar geometry: angle wrapping, frames, obstacle domains, point–ellipse distance.

docs/method.md §1-§2. Every function is written for one point / one ellipse and
broadcasts over leading axes; batch with ``jax.vmap`` outside.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

SQRT3 = 3.0**0.5


def wrap(angle: ArrayLike) -> jax.Array:
    """Map angles (rad) to (−π, π] (docs/method.md §1)."""
    angle = jnp.asarray(angle)
    wrapped = jnp.remainder(angle + jnp.pi, 2 * jnp.pi) - jnp.pi
    return jnp.where(wrapped == -jnp.pi, jnp.pi, wrapped)


def unit(angle: ArrayLike) -> jax.Array:
    """(…, 2) unit vector (cos ψ, sin ψ) of a heading ψ (rad)."""
    angle = jnp.asarray(angle)
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)


def to_body(vec: ArrayLike, heading: ArrayLike) -> jax.Array:
    """Rotate inertial (…, 2) vectors into the frame with x along ``heading`` (Rᵀv)."""
    vec = jnp.asarray(vec)
    c, s = jnp.cos(heading), jnp.sin(heading)
    c, s = jnp.asarray(c)[..., None], jnp.asarray(s)[..., None]
    x, y = vec[..., 0:1], vec[..., 1:2]
    return jnp.concatenate([c * x + s * y, -s * x + c * y], axis=-1)


def safe_sqrt(x: ArrayLike) -> jax.Array:
    """√max(x, 0) with a finite (zero) gradient where x ≤ 0 (double-where trick)."""
    x = jnp.asarray(x)
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def safe_norm(vec: ArrayLike, axis: int = -1) -> jax.Array:
    """Euclidean norm with a finite gradient at zero (double-where trick)."""
    vec = jnp.asarray(vec)
    sq = jnp.sum(vec * vec, axis=axis)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def obstacle_semi_axes(
    length: ArrayLike, beam: ArrayLike
) -> tuple[jax.Array, jax.Array]:
    """Semi-axes (a, b) in m of the obstacle planar domain D_obs (eq. obs_domain).

    The maximal horizontal cross-section of the minimum-volume ellipsoid enclosing the
    L × B × D cuboid: a = √3·L/2 along the heading, b = √3·B/2 across it.
    """
    return SQRT3 * jnp.asarray(length) / 2, SQRT3 * jnp.asarray(beam) / 2


def _eberly_root(
    g0_num: jax.Array,
    g1_num: jax.Array,
    c: jax.Array,
    minor: jax.Array,
    u0: jax.Array,
    iterations: int,
    bisections: int,
) -> jax.Array:
    """Root u of F(u) = (g0_num/(u + c))² + (g1_num/u)² − 1 from u0 (F(u0) ≥ 0).

    F is convex and decreasing: log-space bisection of [u0, hi], then Newton from the
    left end of the bracket (:func:`ellipse_foot`).
    """

    def residual(u):
        g0, g1 = g0_num / (u + c), g1_num / u
        return g0 * g0 + g1 * g1 - 1.0

    # Bracket: F(lo) ≥ 0 at lo = u₀; F(hi) < 0 at hi = ‖(major·y₀, minor·y₁)‖ + minor²
    # (there Σ (e_i y_i/(t + e_i²))² < Σ (e_i y_i)²/t² = 1). Halve it in log space,
    # then Newton from the left end: few steps even when hi/lo is huge.
    hi = jnp.sqrt(g0_num * g0_num + g1_num * g1_num) + minor * minor
    hi = jnp.maximum(hi, u0)

    def bisect(_, bracket):
        lo, hi = bracket
        mid = jnp.sqrt(lo * hi)
        left = residual(mid) >= 0
        return jnp.where(left, mid, lo), jnp.where(left, hi, mid)

    u, _ = jax.lax.fori_loop(0, bisections, bisect, (u0, hi))

    def newton(_, u):
        s, r = 1.0 / (u + c), 1.0 / u
        g0, g1 = g0_num * s, g1_num * r
        f = g0 * g0 + g1 * g1 - 1.0
        half_slope = g0 * g0 * s + g1 * g1 * r  # −F'(u)/2
        half_slope = jnp.where(half_slope > 0, half_slope, 1.0)
        return jnp.maximum(u + 0.5 * f / half_slope, 0.5 * u)

    return jax.lax.fori_loop(0, iterations, newton, u)


def ellipse_foot(
    px: ArrayLike,
    py: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    iterations: int = 8,
    bisections: int = 6,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Signed distance and closest boundary point of an axis-aligned ellipse.

    The ellipse is x²/a² + y²/b² ≤ 1, centred at the origin. The foot point of
    (y₀, y₁) is x_i = e_i² y_i / (t + e_i²) with t the root of
    Σ (e_i y_i / (t + e_i²))² = 1 (Eberly). We solve for u = t + minor² > 0 so that the
    minor-axis coordinate minor²·y₁/u keeps full relative precision, by Newton's method
    from u₀ = max(major·|y₀| − (major² − minor²), minor·|y₁|), where the function is
    ≥ 0: being convex and decreasing, Newton converges monotonically from there. The
    one case the root formula does not cover (on the major axis, inside, where the
    foot point leaves the axis) is closed-form. Newton alone can need many steps when
    u₀ is far left of the root (points near the evolute, elongated ellipses), so the
    bracket [u₀, ‖(major·y₀, minor·y₁)‖ + minor²] is first halved ``bisections`` times
    in log space.

    Components are passed separately (structure of arrays) and the Newton steps run
    in a ``fori_loop``: both keep XLA's CPU code vectorised
    (docs/results/performance.md).

    Args:
        px, py: (…) m, point in the ellipse frame.
        a, b: (…) m, semi-axes along x and y (any order, > 0).
        iterations: Newton steps (static).
        bisections: log-space bisection steps before Newton (static). The defaults
            (6 + 8) reach float64 round-off for aspect ratios to 10³ and distances to
            30 semi-axes (tests/core/test_geometry.py); the VO's end-point test uses
            fewer (``Config.vo_bisections`` + ``vo_newton_iterations``: error
            < 1e-3 m).

    Returns:
        signed distance (…) m (negative inside), foot point x (…) m, y (…) m.
    """
    px, py = jnp.asarray(px), jnp.asarray(py)
    a, b = jnp.asarray(a), jnp.asarray(b)
    swap = b > a
    major, minor = jnp.maximum(a, b), jnp.minimum(a, b)
    p0 = jnp.where(swap, py, px)
    p1 = jnp.where(swap, px, py)
    y0, y1 = jnp.abs(p0), jnp.abs(p1)
    c = (major - minor) * (major + minor)  # exactly 0 for a circle, also under jit
    g0_num = major * y0
    # Root formula (y1 > 0, or y1 = 0 with the foot point on the axis).
    u = jnp.maximum(g0_num - c, minor * y1)
    u_ok = u > 0
    u = jnp.where(u_ok, u, 1.0)
    g1_num = jnp.where(u_ok, minor * y1, 0.0)

    u = _eberly_root(g0_num, g1_num, c, minor, u, iterations, bisections)
    x0 = major * g0_num / (u + c)
    x1 = minor * g1_num / u
    # Closed form: on the major axis, inside, |y0| < c/major → the foot leaves the axis.
    use_axis = (y1 <= 0) & ~u_ok
    c_safe = jnp.where(c > 0, c, 1.0)
    ax0 = jnp.minimum(jnp.where(c > 0, major * g0_num / c_safe, 0.0), major)
    ax1 = minor * safe_sqrt(1.0 - (ax0 / major) ** 2)
    x0 = jnp.where(use_axis, ax0, x0)
    x1 = jnp.where(use_axis, ax1, x1)

    d0, d1 = y0 - x0, y1 - x1
    sq = d0 * d0 + d1 * d1
    dist = safe_sqrt(sq)
    inside = (y0 / major) ** 2 + (y1 / minor) ** 2 < 1.0
    signed = jnp.where(inside, -dist, dist)
    foot0 = jnp.where(p0 < 0, -x0, x0)
    foot1 = jnp.where(p1 < 0, -x1, x1)
    return signed, jnp.where(swap, foot1, foot0), jnp.where(swap, foot0, foot1)


def endpoint_bounds(
    px: ArrayLike, py: ArrayLike, a: ArrayLike, b: ArrayLike
) -> tuple[jax.Array, jax.Array]:
    """Cheap lower and upper bounds (…) m of dist(p, D_obs) for p outside the ellipse.

    docs/method.md §2 (VO screening; rh-search's screen too). From the radial point of
    the ellipse one Newton step on the foot angle gives a boundary point
    x = (a cos θ, b sin θ) with outward normal n: |p − x| is an upper bound
    (x ∈ ∂D_obs) and n·(p − x) a lower bound (the support line at x separates p from
    the convex D_obs). Both are exact at the
    true foot point; after one step their gap is of second order. No iteration, no
    transcendental function. Not meaningful for p inside (callers only use it for
    segments that stay outside).
    """
    px, py = jnp.asarray(px), jnp.asarray(py)
    gx, gy = px / a, py / b
    rho = safe_sqrt(gx * gx + gy * gy)
    inv = 1.0 / jnp.where(rho > 0, rho, 1.0)
    c, s = jnp.where(rho > 0, gx * inv, 1.0), gy * inv
    k = (a - b) * (a + b)
    f = k * s * c - a * px * s + b * py * c
    slope = k * (c * c - s * s) - a * px * c - b * py * s
    step = jnp.where(slope < 0, -f / jnp.where(slope < 0, slope, -1.0), 0.0)
    step = jnp.clip(step, -0.5, 0.5)
    norm = 1.0 / jnp.sqrt(1.0 + step * step)
    c, s = (c - step * s) * norm, (s + step * c) * norm
    dx, dy = px - a * c, py - b * s
    upper = safe_sqrt(dx * dx + dy * dy)
    nx, ny = c / a, s / b
    lower = (nx * dx + ny * dy) / jnp.sqrt(nx * nx + ny * ny)
    return lower, upper


def ellipse_closest_point(
    point: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    iterations: int = 8,
    bisections: int = 6,
) -> tuple[jax.Array, jax.Array]:
    """:func:`ellipse_foot` for (…, 2) points.

    Returns:
        (signed distance (…) m, negative inside; closest boundary point (…, 2) m).
    """
    point = jnp.asarray(point)
    signed, fx, fy = ellipse_foot(
        point[..., 0], point[..., 1], a, b, iterations, bisections
    )
    return signed, jnp.stack([fx, fy], axis=-1)


def ellipse_signed_distance(
    point: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    iterations: int = 8,
    bisections: int = 6,
) -> jax.Array:
    """Signed distance (…) m from ``point`` (…, 2) to the ellipse x²/a² + y²/b² ≤ 1.

    Negative inside. See :func:`ellipse_closest_point` (docs/method.md §2, metrics).
    """
    return ellipse_closest_point(point, a, b, iterations, bisections)[0]


def obstacle_signed_distance(
    point_xy: ArrayLike,
    obstacle_xy: ArrayLike,
    obstacle_heading: ArrayLike,
    length: ArrayLike,
    beam: ArrayLike,
    iterations: int = 8,
) -> jax.Array:
    """Signed distance (…) m from ``point_xy`` to the obstacle planar domain D_obs."""
    a, b = obstacle_semi_axes(length, beam)
    rel = to_body(jnp.asarray(point_xy) - jnp.asarray(obstacle_xy), obstacle_heading)
    return ellipse_signed_distance(rel, a, b, iterations)
