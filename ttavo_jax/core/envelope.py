"""Tether ellipsoidal envelope and tether planar-domain radius.

Paper §II, docs/method.md §2.

The envelope is the prolate spheroid with foci p_USV, p_HROV and distance sum L
(eq. tether_ellipse / tether_quad). Its horizontal cross-section at depth z is an
ellipse whose centre, semi-axes and principal directions follow in closed form from
completing the square; see :func:`cross_section`.

Design note (docs/method.md §2): the USV is a focus, so the section centre m lies on the
horizontal line through p_USV,xy along e₁ (the horizontal projection of the major
axis). The squared distance from p_USV,xy to the boundary point at angle θ is then

    f(θ) = (w₁ + s₁ cos θ)² + s₂² sin² θ = w₁² + s₂² + 2 w₁ s₁ c + (s₁² − s₂²) c²,

a convex quadratic in c = cos θ (s₁ ≥ s₂). Its maximum over any set of angles is taken
at the largest or smallest c in the set, so the paper's max over N_θ samples equals
max(f(θ=0), f(θ=θ_{⌊N_θ/2⌋})) exactly, and the exact maximum over the whole ellipse
is (|w₁| + s₁)². No N_θ-point loop is needed for r_disc.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, safe_sqrt
from ttavo_jax.core.types import Config, Observation, Params

DEGENERATE_MINOR = 1e-6  # m, b = c when L ≤ d (docs/method.md §2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Spheroid:
    """Tether ellipsoid (eq. tether_quad) with equal minor semi-axes b = c.

    Attributes:
        center: (3,) m, midpoint of the foci.
        axis: (3,) unit major-axis direction e_a (USV → HROV).
        a, b: () m, semi-axes.
        focal_distance: () m, d_UH.
        overstretched: () bool, L ≤ d (degenerate segment envelope).
    """

    center: jax.Array
    axis: jax.Array
    a: jax.Array
    b: jax.Array
    focal_distance: jax.Array
    overstretched: jax.Array

    def shape_matrix(self) -> jax.Array:
        """(3, 3) A_tet = R diag(a⁻², b⁻², b⁻²) Rᵀ = b⁻² I + (a⁻² − b⁻²) e_a e_aᵀ."""
        e = self.axis
        return jnp.eye(3) / self.b**2 + (1 / self.a**2 - 1 / self.b**2) * jnp.outer(
            e, e
        )


def tether_spheroid(
    usv_position: ArrayLike, hrov_position: ArrayLike, tether_length: ArrayLike
) -> Spheroid:
    """Tether envelope from the foci and the deployed length (eq. tether_ellipse).

    a = L/2, b = c = ½√(L² − d²). If L ≤ d the envelope degenerates to the segment
    between the foci: a = d/2, b = 1e-6 m (never NaN, reported as ``overstretched``).
    If d = 0 the axis is taken vertical (the spheroid is then a sphere).
    """
    p_u = jnp.asarray(usv_position)
    p_h = jnp.asarray(hrov_position)
    length = jnp.asarray(tether_length)
    delta = p_h - p_u
    d = safe_norm(delta)
    d_ok = d > 0
    axis = jnp.where(
        d_ok, delta / jnp.where(d_ok, d, 1.0), jnp.array([0.0, 0.0, -1.0], delta.dtype)
    )
    over = length <= d
    a = jnp.where(over, d / 2, length / 2)
    b2 = jnp.where(over, 0.0, (length * length - d * d) / 4)
    b = jnp.maximum(safe_sqrt(b2), DEGENERATE_MINOR)
    a = jnp.maximum(a, b)
    return Spheroid((p_u + p_h) / 2, axis, a, b, d, over)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CrossSection:
    """Horizontal cross-section {x_xy : (x − c)ᵀA(x − c) ≤ 1, x = (x_xy, z)}.

    Parameterised as m + s₁ cos θ e₁ + s₂ sin θ e₂ (docs/method.md §2), s₁ ≥ s₂.

    Attributes:
        center: (…, 2) m, m.
        major_dir: (…, 2) unit e₁ (horizontal projection of e_a; +x if vertical);
            e₂ = e₁ rotated +90°.
        s1, s2: (…) m, semi-axes (0 where empty).
        nonempty: (…) bool, a single point counts as non-empty.
        offset: (…) m, w₁ = (m − p_USV,xy)·e₁ (m − p_USV,xy is parallel to e₁).
    """

    center: jax.Array
    major_dir: jax.Array
    s1: jax.Array
    s2: jax.Array
    nonempty: jax.Array
    offset: jax.Array


def cross_section(
    spheroid: Spheroid, usv_xy: ArrayLike, depth: ArrayLike
) -> CrossSection:
    """Cross-section of the tether spheroid at height(s) ``depth`` (…) m (z up).

    With e_a = (h·ê, e_z), ζ = z − c_z and Λ = a² e_z² + b² h², completing the square
    in the quadratic form gives the section ellipse

        ρ = 1 − ζ²/Λ, s₁² = ρ a² b²/Λ, s₂² = ρ b², m = c_xy + (a² − b²) e_z h ζ/Λ · ê.

    It is empty when ρ < 0.
    """
    depth = jnp.asarray(depth)
    e = spheroid.axis
    a, b = spheroid.a, spheroid.b
    h = safe_norm(e[:2])
    ez = e[2]
    h_ok = h > 1e-12
    e1 = jnp.where(
        h_ok, e[:2] / jnp.where(h_ok, h, 1.0), jnp.array([1.0, 0.0], e.dtype)
    )
    lam = jnp.maximum(a * a * ez * ez + b * b * h * h, 1e-300)
    zeta = depth - spheroid.center[2]
    rho = 1.0 - zeta * zeta / lam
    nonempty = rho >= 0
    rho_c = jnp.maximum(rho, 0.0)
    s1 = safe_sqrt(rho_c * a * a * b * b / lam)
    s2 = b * safe_sqrt(rho_c)
    alpha0 = (a * a - b * b) * ez * h * zeta / lam
    center_xy = spheroid.center[:2]
    usv_xy = jnp.asarray(usv_xy)
    # Offset of the section centre from the USV along e₁: (c_xy − p_xy)·e₁ + α₀.
    offset = jnp.dot(center_xy - usv_xy, e1) + alpha0
    center = center_xy + alpha0[..., None] * e1
    e1b = jnp.broadcast_to(e1, center.shape)
    return CrossSection(center, e1b, s1, s2, nonempty, offset)


def boundary_points(section: CrossSection, n_theta: int) -> jax.Array:
    """(…, N_θ, 2) m, boundary samples at θ_j = 2πj/N_θ (the paper's sampling).

    For plots and tests; :func:`disc_radius` does not need them (module docstring).
    """
    dtype = section.center.dtype
    theta = 2 * jnp.pi * jnp.arange(n_theta, dtype=dtype) / n_theta
    e1 = section.major_dir
    e2 = jnp.stack([-e1[..., 1], e1[..., 0]], axis=-1)
    c = jnp.cos(theta)[:, None]
    s = jnp.sin(theta)[:, None]
    return (
        section.center[..., None, :]
        + section.s1[..., None, None] * c * e1[..., None, :]
        + section.s2[..., None, None] * s * e2[..., None, :]
    )


def layer_depths(draft: ArrayLike, n_layers: int) -> jax.Array:
    """(…, N_z) m, z_k = −(k−1)/(N_z−1)·D, k = 1..N_z (docs/method.md §2)."""
    draft = jnp.asarray(draft)
    frac = jnp.arange(n_layers, dtype=draft.dtype) / (n_layers - 1)
    return -draft[..., None] * frac


def layer_max_distance(section: CrossSection, n_theta: int, mode: str) -> jax.Array:
    """(…) m, max distance from p_USV,xy to the section boundary (module docstring).

    ``mode="sampled"``: max over θ_j = 2πj/N_θ (attained at j = 0 or j = ⌊N_θ/2⌋);
    ``mode="exact"``: max over the whole ellipse, |w₁| + s₁ (never smaller).
    """
    w1, s1, s2 = section.offset, section.s1, section.s2
    if mode == "exact":
        return jnp.abs(w1) + s1
    c_min = math.cos(2 * math.pi * (n_theta // 2) / n_theta)

    def f(c: float) -> jax.Array:
        return (w1 + s1 * c) ** 2 + (s2 * s2) * (1.0 - c * c)

    return safe_sqrt(jnp.maximum(f(1.0), f(c_min)))


def disc_radius(
    usv_position: ArrayLike,
    hrov_position: ArrayLike,
    tether_length: ArrayLike,
    draft: ArrayLike,
    sampling_margin: ArrayLike,
    safety_radius: ArrayLike,
    n_layers: int = 10,
    n_theta: int = 360,
    mode: str = "sampled",
) -> jax.Array:
    """Tether planar-domain radius r_disc,i per obstacle (eq. tether_domain).

    r_disc = max(max_q ‖q − p_USV,xy‖ + δ_samp, r_safe) over the sampled boundary
    points of the non-empty sections at the obstacle's depth layers.

    Args:
        usv_position, hrov_position: (3,) m, the foci.
        tether_length: () m, L_tet^{t−Δt}.
        draft: (N,) m, obstacle drafts D_obs,i (r_disc depends on i only through it).
        sampling_margin: () m, δ_samp.
        safety_radius: () m, r_safe.
        n_layers, n_theta, mode: static, N_z, N_θ and ``"sampled"`` | ``"exact"``.

    Returns:
        (N,) m.
    """
    spheroid = tether_spheroid(usv_position, hrov_position, tether_length)
    depths = layer_depths(draft, n_layers)  # (N, N_z)
    section = cross_section(spheroid, jnp.asarray(usv_position)[:2], depths)
    r = layer_max_distance(section, n_theta, mode)
    r = jnp.where(section.nonempty, r, -jnp.inf)
    return jnp.maximum(jnp.max(r, axis=-1) + sampling_margin, safety_radius)


def tether_radius(
    config: Config, params: Params, obs: Observation, tether_length: ArrayLike
) -> jax.Array:
    """(N,) m, tether-aware r_disc,i from L_prev and the foci (eq. tether_domain)."""
    return disc_radius(
        obs.usv_position,
        obs.hrov_position,
        tether_length,
        obs.obstacles.draft,
        params.sampling_margin,
        params.usv_safety_radius,
        n_layers=config.depth_layers,
        n_theta=config.boundary_samples,
        mode=config.envelope_mode,
    )
