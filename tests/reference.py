"""Independent float64 NumPy references for the planner kernels (tests only).

Written from docs/method.md §2–§3 and the paper's equations. This module never imports
``ttavo_jax``: the tests compare the JAX kernels with code that shares none of their
algorithms:

* point–ellipse distance: dense sampling of the ellipse parameter plus golden-section
  refinement (the kernel uses Newton's method on Eberly's root function);
* VO clearance: a τ grid plus golden-section refinement of the convex function
  τ ↦ dist(r(τ), D_obs) (the kernel uses closed-form tangent points);
* tether envelope: the focal definition |x − f₁| + |x − f₂| ≤ L and a Schur
  complement of the inverse shape matrix (the kernel completes the square in closed
  form);
* r_disc: literal boundary sampling of every layer (the kernel takes a closed-form
  maximum over two angles).

All functions are vectorised over leading axes; the batch is evaluated in chunks so
that the suite runs in seconds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
DEGENERATE_MINOR = 1e-6  # m, docs/method.md §2: b = c = ε when L ≤ d
SQRT3 = np.sqrt(3.0)


# --------------------------------------------------------------------------- angles
def wrap(angle: np.ndarray) -> np.ndarray:
    """Map to (−π, π] (docs/method.md §1): α − 2π·⌈(α − π)/2π⌉."""
    angle = np.asarray(angle, float)
    return angle - 2.0 * np.pi * np.ceil((angle - np.pi) / (2.0 * np.pi))


def to_body(vec: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Inertial (…, 2) vectors in a frame whose x axis points along ``heading``."""
    vec = np.asarray(vec, float)
    rot = np.stack(
        [
            np.stack([np.cos(heading), -np.sin(heading)], -1),
            np.stack([np.sin(heading), np.cos(heading)], -1),
        ],
        -2,
    )  # R(ψ), columns = body axes in the inertial frame
    return np.einsum("...ji,...j->...i", rot, vec)  # Rᵀ v


def obstacle_semi_axes(length, beam):
    """Paper §II-A: a = √3·L/2, b = √3·B/2 (maximal cross-section of the MVEE)."""
    return SQRT3 * np.asarray(length, float) / 2, SQRT3 * np.asarray(beam, float) / 2


# -------------------------------------------------------------------- golden section
def golden_minimize(
    fun: Callable[[np.ndarray], np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    iterations: int = 80,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised golden-section search on [lo, hi]; returns the best point and value.

    The best value over every evaluated point (end-points included) is returned, so a
    minimum at an end of the bracket is found exactly.
    """
    lo = np.asarray(lo, float).copy()
    hi = np.asarray(hi, float).copy()
    x1 = hi - GOLDEN * (hi - lo)
    x2 = lo + GOLDEN * (hi - lo)
    f1, f2 = fun(x1), fun(x2)
    flo, fhi = fun(lo), fun(hi)
    cands = np.stack([lo, hi, x1, x2])
    vals = np.stack([flo, fhi, f1, f2])
    k = np.argmin(vals, axis=0)
    best_x = np.take_along_axis(cands, k[None], 0)[0]
    best_f = np.take_along_axis(vals, k[None], 0)[0]
    for _ in range(iterations):
        left = f1 <= f2  # the minimum lies in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new_x = np.where(left, hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo))
        new_f = fun(new_x)
        x2, f2, x1, f1 = (
            np.where(left, x1, new_x),
            np.where(left, f1, new_f),
            np.where(left, new_x, x2),
            np.where(left, new_f, f2),
        )
        better = new_f < best_f
        best_x = np.where(better, new_x, best_x)
        best_f = np.where(better, new_f, best_f)
    return best_x, best_f


# ------------------------------------------------------------ point–ellipse distance
def _inside(x, y, a, b):
    return (x / a) ** 2 + (y / b) ** 2 < 1.0


def ellipse_signed_distance_dense(
    points: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    n_samples: int = 4096,
    n_keep: int = 4,
    iterations: int = 80,
    chunk: int = 256,
) -> np.ndarray:
    """Signed distance (negative inside) from (n, 2) points to x²/a² + y²/b² ≤ 1.

    Robust brute force: the distance to (a cos θ, b sin θ) on a dense grid of θ over
    the whole circle, then golden-section refinement in the two neighbouring cells of
    the ``n_keep`` best discrete local minima. No symmetry or root formula is used.
    """
    points = np.asarray(points, float).reshape(-1, 2)
    n = points.shape[0]
    a = np.broadcast_to(np.asarray(a, float), (n,))
    b = np.broadcast_to(np.asarray(b, float), (n,))
    theta = 2.0 * np.pi * np.arange(n_samples) / n_samples
    dtheta = 2.0 * np.pi / n_samples
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    out = np.empty(n)
    keep = min(n_keep, n_samples)
    for s in range(0, n, chunk):
        px, py = points[s : s + chunk, :1], points[s : s + chunk, 1:]
        aa, bb = a[s : s + chunk, None], b[s : s + chunk, None]
        d = np.hypot(px - aa * cos_t, py - bb * sin_t)
        locmin = (d <= np.roll(d, 1, axis=1)) & (d <= np.roll(d, -1, axis=1))
        score = np.where(locmin, d, np.inf)
        idx = np.argpartition(score, keep - 1, axis=1)[:, :keep]
        t0 = theta[idx]

        def fun(t, px=px, py=py, aa=aa, bb=bb):
            return np.hypot(px - aa * np.cos(t), py - bb * np.sin(t))

        _, fbest = golden_minimize(fun, t0 - dtheta, t0 + dtheta, iterations)
        dist = np.minimum(fbest.min(axis=1), d.min(axis=1))
        inside = _inside(px[:, 0], py[:, 0], aa[:, 0], bb[:, 0])
        out[s : s + chunk] = np.where(inside, -dist, dist)
    return out


def ellipse_distance_quarter(
    x: np.ndarray,
    y: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    iterations: int = 52,
) -> np.ndarray:
    """Unsigned distance from (x, y) to the ellipse *curve* (fast, any shapes).

    By the reflection symmetries the closest boundary point of (|x|, |y|) lies on the
    first-quadrant arc θ ∈ [0, π/2]. There the squared distance has derivative
    g(θ) = a|x| sin θ − b|y| cos θ − (a² − b²) sin θ cos θ with g(0) ≤ 0 ≤ g(π/2) and a
    single sign change (a point of the closed quadrant has one normal foot on the
    arc), so bisection on the sign of g brackets the foot. θ = 2·atan(t), t ∈ [0, 1],
    avoids trigonometric calls; 52 halvings reach t to 2e-16.
    """
    x, y, a, b = np.broadcast_arrays(
        np.abs(np.asarray(x, float)), np.abs(np.asarray(y, float)), a, b
    )
    ax, by, c = a * x, b * y, a * a - b * b
    lo = np.zeros(x.shape)
    hi = np.ones(x.shape)
    for _ in range(iterations):
        t = 0.5 * (lo + hi)
        den = 1.0 / (1.0 + t * t)
        cos_t, sin_t = (1.0 - t * t) * den, 2.0 * t * den
        descending = ax * sin_t - by * cos_t - c * sin_t * cos_t < 0
        lo = np.where(descending, t, lo)
        hi = np.where(descending, hi, t)
    best = np.full(x.shape, np.inf)
    for t in (lo, hi, np.zeros(x.shape), np.ones(x.shape)):
        den = 1.0 / (1.0 + t * t)
        d = np.hypot(x - a * (1.0 - t * t) * den, y - b * 2.0 * t * den)
        best = np.minimum(best, d)
    return best


def ellipse_signed_distance_fast(points, a, b) -> np.ndarray:
    """Signed distance via :func:`ellipse_distance_quarter` (points (…, 2))."""
    points = np.asarray(points, float)
    x, y = points[..., 0], points[..., 1]
    d = ellipse_distance_quarter(x, y, a, b)
    return np.where(_inside(x, y, a, b), -d, d)


def segment_clearance(
    r0: np.ndarray,
    rel_velocity: np.ndarray,
    horizon: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    radius: np.ndarray,
    heading: np.ndarray | None = None,
    n_tau: int = 17,
    iterations: int = 50,
    chunk: int = 16384,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact VO clearance min_{τ∈[0,T_h]} dist(r0 + τw, D_obs) − r_disc (§2 of
    docs/method.md).

    ``dist`` is the point-to-set distance (0 inside D_obs). It is convex in τ (distance
    to a convex set along an affine path), so a τ grid plus golden-section refinement
    in the two cells around the grid minimum gives the global minimum.

    Args:
        r0: (n, 2) m, USV minus obstacle position (in the obstacle frame, or in the
            inertial frame when ``heading`` is given).
        rel_velocity: (n, 2) m/s, v − v_obs in the same frame as r0.
        horizon, a, b, radius: (n,) T_h, semi-axes, r_disc.
        heading: (n,) rad obstacle heading (inputs inertial), or None.

    Returns:
        (clearance (n,) m, minimum distance to D_obs (n,) m — 0 when the segment
        enters D_obs).
    """
    r0 = np.asarray(r0, float).reshape(-1, 2)
    n = r0.shape[0]

    def bc(v):
        return np.broadcast_to(np.asarray(v, float), (n,))

    w = np.broadcast_to(np.asarray(rel_velocity, float), (n, 2))
    horizon, a, b, radius = bc(horizon), bc(a), bc(b), bc(radius)
    hd = None if heading is None else bc(heading)
    out = np.empty(n)
    for s in range(0, n, chunk):
        sl = slice(s, s + chunk)
        r0c, wc, ac, bcc = r0[sl], w[sl], a[sl, None], b[sl, None]
        hc = None if hd is None else hd[sl, None]

        def dist_plus(tau, r0c=r0c, wc=wc, ac=ac, bcc=bcc, hc=hc):
            p = r0c[:, None, :] + tau[..., None] * wc[:, None, :]
            if hc is not None:
                p = to_body(p, hc)
            x, y = p[..., 0], p[..., 1]
            d = ellipse_distance_quarter(x, y, ac, bcc)
            return np.where(_inside(x, y, ac, bcc), 0.0, d)

        taus = horizon[sl, None] * np.linspace(0.0, 1.0, n_tau)
        vals = dist_plus(taus)
        j = np.argmin(vals, axis=1)
        rows = np.arange(taus.shape[0])
        lo = taus[rows, np.maximum(j - 1, 0)]
        hi = taus[rows, np.minimum(j + 1, n_tau - 1)]
        _, best = golden_minimize(
            lambda t, f=dist_plus: f(t[:, None])[:, 0], lo, hi, iterations
        )
        out[sl] = np.minimum(best, vals.min(axis=1))
    return out - radius, out


# ----------------------------------------------------------------- tether envelope
def spheroid(p_usv, p_hrov, length) -> dict[str, np.ndarray]:
    """Tether ellipsoid (eq. tether_ellipse / tether_quad), leading axes vectorised.

    a = L/2, b = c = ½√(L² − d²); L ≤ d: a = d/2, b = ε (docs/method.md §2). b is
    floored at ε so that L → d⁺ is continuous. d = 0: axis −z (a sphere, any axis
    will do).
    A = R diag(a⁻², b⁻², b⁻²) Rᵀ with an explicit right-handed basis R = [e_a e_b e_c].
    """
    p_u = np.asarray(p_usv, float)
    p_h = np.asarray(p_hrov, float)
    length = np.asarray(length, float)
    delta = p_h - p_u
    d = np.linalg.norm(delta, axis=-1)
    over = length <= d
    a = np.where(over, d / 2, length / 2)
    b = np.where(
        over,
        DEGENERATE_MINOR,
        np.maximum(0.5 * np.sqrt(np.maximum(length**2 - d**2, 0.0)), DEGENERATE_MINOR),
    )
    a = np.maximum(a, b)
    safe_d = np.where(d > 0, d, 1.0)
    axis = np.where(
        (d > 0)[..., None], delta / safe_d[..., None], np.array([0.0, 0.0, -1.0])
    )
    helper = np.where(
        (np.abs(axis[..., 2]) > 0.9)[..., None],
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
    )
    e_b = np.cross(axis, helper)
    e_b = e_b / np.linalg.norm(e_b, axis=-1, keepdims=True)
    e_c = np.cross(axis, e_b)
    rot = np.stack([axis, e_b, e_c], axis=-1)  # columns
    diag = np.stack([a**-2, b**-2, b**-2], -1)
    diag_inv = np.stack([a**2, b**2, b**2], -1)
    shape = np.einsum("...ik,...k,...jk->...ij", rot, diag, rot)
    shape_inv = np.einsum("...ik,...k,...jk->...ij", rot, diag_inv, rot)
    return dict(
        center=(p_u + p_h) / 2,
        axis=axis,
        a=a,
        b=b,
        d=d,
        overstretched=over,
        A=shape,
        A_inv=shape_inv,
        p_usv=p_u,
        p_hrov=p_h,
        length=length,
    )


def focal_sum(x, p_usv, p_hrov) -> np.ndarray:
    """|x − p_USV| + |x − p_HROV| (eq. tether_ellipse: inside iff ≤ L)."""
    x = np.asarray(x, float)
    return np.linalg.norm(x - p_usv, axis=-1) + np.linalg.norm(x - p_hrov, axis=-1)


def quadratic_form(x, center, shape) -> np.ndarray:
    """(x − c)ᵀ A (x − c) for x (…, 3)."""
    r = np.asarray(x, float) - center
    return np.einsum("...i,...ij,...j->...", r, shape, r)


def cross_section(sph: dict, usv_xy, depth) -> dict[str, np.ndarray]:
    """Horizontal section {x_xy : (x − c)ᵀA(x − c) ≤ 1} at height ``depth``.

    Via the inverse shape matrix P = A⁻¹ (well conditioned): with ζ = z − c_z,
    min over x_xy of the form is ζ²/P_zz, the minimiser is m = c_xy + ζ P_xz/P_zz, and
    the section is (x − m)ᵀ S⁻¹ (x − m) ≤ ρ with ρ = 1 − ζ²/P_zz and
    S = P_xx − P_xz P_xzᵀ/P_zz (Schur complement = (A_xx)⁻¹).
    e₁ is the horizontal projection of the major axis (+x if vertical) — the section
    is symmetric about the vertical plane through the axis, so e₁ is principal; the
    tests check e₁ᵀ S e₂ = 0.

    ``sph`` has leading shape (…); ``depth`` (…, k). Outputs have shape (…, k).
    """
    depth = np.asarray(depth, float)
    p = sph["A_inv"]
    pzz = p[..., 2, 2][..., None]
    pxz = p[..., :2, 2][..., None, :]
    pxx = p[..., :2, :2][..., None, :, :]
    zeta = depth - sph["center"][..., 2:3]
    rho = 1.0 - zeta**2 / pzz
    center = sph["center"][..., None, :2] + (zeta / pzz)[..., None] * pxz
    s_mat = pxx - pxz[..., :, None] * pxz[..., None, :] / pzz[..., None, None]
    horiz = sph["axis"][..., :2]
    hn = np.linalg.norm(horiz, axis=-1, keepdims=True)
    e1 = np.where(hn > 1e-12, horiz / np.where(hn > 0, hn, 1.0), np.array([1.0, 0.0]))
    e1 = np.broadcast_to(e1[..., None, :], center.shape)
    e2 = np.stack([-e1[..., 1], e1[..., 0]], -1)
    rho_c = np.maximum(rho, 0.0)
    v11 = np.einsum("...i,...ij,...j->...", e1, s_mat, e1)
    v22 = np.einsum("...i,...ij,...j->...", e2, s_mat, e2)
    v12 = np.einsum("...i,...ij,...j->...", e1, s_mat, e2)
    usv_xy = np.asarray(usv_xy, float)[..., None, :]
    return dict(
        center=center,
        e1=e1,
        e2=e2,
        s1=np.sqrt(rho_c * v11),
        s2=np.sqrt(rho_c * v22),
        rho=rho,
        nonempty=rho >= 0,
        offset=np.sum((center - usv_xy) * e1, -1),
        off_diagonal=v12,
        s_matrix=s_mat,
    )


def section_points(sec: dict, theta: np.ndarray) -> np.ndarray:
    """(…, n_θ, 2) boundary points m + s₁cos θ e₁ + s₂ sin θ e₂ (docs/method.md §2)."""
    c, s = np.cos(theta), np.sin(theta)
    return (
        sec["center"][..., None, :]
        + (sec["s1"][..., None] * c)[..., None] * sec["e1"][..., None, :]
        + (sec["s2"][..., None] * s)[..., None] * sec["e2"][..., None, :]
    )


def layer_depths(draft, n_layers: int) -> np.ndarray:
    """z_k = −(k−1)/(N_z−1)·D, k = 1..N_z (paper §II-B), shape (…, N_z)."""
    k = np.arange(1, n_layers + 1)
    return -((k - 1) / (n_layers - 1)) * np.asarray(draft, float)[..., None]


def disc_radius_literal(
    p_usv, p_hrov, length, drafts, margin, safety_radius, n_layers, n_theta
) -> np.ndarray:
    """r_disc,i exactly as the paper computes it (eq. tether_domain).

    For each obstacle draft: N_z layers, N_θ boundary samples θ_j = 2πj/N_θ of every
    non-empty section, the farthest sample from p_USV,xy, + δ_samp, max with r_safe.

    Args:
        p_usv, p_hrov: (G, 3); length: (G,); drafts: (G, N).
    Returns:
        (G, N) m.
    """
    p_usv = np.asarray(p_usv, float)
    drafts = np.asarray(drafts, float)
    sph = spheroid(p_usv, p_hrov, length)
    g, n = drafts.shape
    depths = layer_depths(drafts, n_layers).reshape(g, n * n_layers)
    sec = cross_section(sph, p_usv[:, :2], depths)  # (G, N·N_z)
    theta = 2.0 * np.pi * np.arange(n_theta) / n_theta
    q = section_points(sec, theta)  # (G, N·N_z, N_θ, 2)
    dist = np.linalg.norm(q - p_usv[:, None, None, :2], axis=-1).max(axis=-1)
    dist = np.where(sec["nonempty"], dist, -np.inf).reshape(g, n, n_layers)
    margin = np.asarray(margin, float)[..., None]
    return np.maximum(dist.max(axis=-1) + margin, np.asarray(safety_radius)[..., None])


def disc_radius_dense(
    p_usv,
    p_hrov,
    length,
    drafts,
    margin,
    safety_radius,
    n_layers,
    n_samples: int = 100_000,
    seed: int = 0,
) -> np.ndarray:
    """True maximum over each section ellipse: 100k samples (random phase) + refinement.

    Same shapes as :func:`disc_radius_literal`. The farthest boundary point is found
    on a dense grid with a random phase offset, then refined by golden-section search
    on the negated distance around the best few grid maxima.
    """
    p_usv = np.asarray(p_usv, float)
    drafts = np.asarray(drafts, float)
    sph = spheroid(p_usv, p_hrov, length)
    g, n = drafts.shape
    depths = layer_depths(drafts, n_layers).reshape(g, n * n_layers)
    sec = cross_section(sph, p_usv[:, :2], depths)
    rng = np.random.default_rng(seed)
    dtheta = 2.0 * np.pi / n_samples
    theta = rng.uniform(0, dtheta) + dtheta * np.arange(n_samples)
    out = np.full((g, n * n_layers), -np.inf)
    for gi in range(g):
        sub = {k: v[gi] for k, v in sec.items()}
        pxy = p_usv[gi, :2]
        q = section_points(sub, theta)  # (L, n_samples, 2)
        dist = np.linalg.norm(q - pxy, axis=-1)
        idx = np.argsort(-dist, axis=-1)[:, :4]
        t0 = theta[idx]

        def neg(t, sub=sub, pxy=pxy):
            c, s = np.cos(t), np.sin(t)
            pts = (
                sub["center"][:, None, :]
                + (sub["s1"][:, None] * c)[..., None] * sub["e1"][:, None, :]
                + (sub["s2"][:, None] * s)[..., None] * sub["e2"][:, None, :]
            )
            return -np.linalg.norm(pts - pxy, axis=-1)

        _, best = golden_minimize(neg, t0 - dtheta, t0 + dtheta, 60)
        layer_max = np.maximum(-best.min(axis=-1), dist.max(axis=-1))
        out[gi] = np.where(sub["nonempty"], layer_max, -np.inf)
    out = out.reshape(g, n, n_layers)
    margin = np.asarray(margin, float)[..., None]
    return np.maximum(out.max(axis=-1) + margin, np.asarray(safety_radius)[..., None])


# ------------------------------------------------------------------ tether management
def available_length(l_prev, l_max, release_rate, dt):
    """L_ava = min(L_max, L_prev + L̇_rel·Δt) (eq. tether_velocity)."""
    return np.minimum(l_max, l_prev + release_rate * dt)


def tether_update(
    l_prev,
    nominal_safe,
    d_uh,
    l0,
    l_max,
    eta,
    release_rate,
    recovery_rate,
    dt,
):
    """eq. tether_update with R_rel / R_rec; returns (L_t, R_rel, R_rec)."""
    nominal_safe = np.asarray(nominal_safe, bool)
    r_rel = ~nominal_safe & (d_uh >= eta * l_prev)
    r_rec = nominal_safe & (l_prev > l0)
    released = np.minimum(l_max, l_prev + release_rate * dt)
    recovered = np.maximum(l0, l_prev - recovery_rate * dt)
    new = np.where(r_rel, released, np.where(r_rec, recovered, l_prev))
    return new, r_rel, r_rec


def separation_direction(p_usv, p_hrov, previous):
    """e_UH from the HROV to the USV (previous valid direction when d_xy = 0)."""
    delta = np.asarray(p_usv, float)[..., :2] - np.asarray(p_hrov, float)[..., :2]
    d_xy = np.hypot(delta[..., 0], delta[..., 1])
    safe = np.where(d_xy > 0, d_xy, 1.0)[..., None]
    e = np.where((d_xy > 0)[..., None], delta / safe, previous)
    return e, d_xy


def c_xy(l_ava, height, d_xy, dt):
    """Allowed horizontal separation rate (eq. tether_velocity).

    With the clamp of docs/method.md §3, step 5.
    """
    return (np.sqrt(np.maximum(l_ava**2 - height**2, 0.0)) - d_xy) / dt


def in_v_tet(v, e_uh, v_hrov, cxy):
    """eq. tether_velocity: e_UHᵀ(v − v_HROV,xy) ≤ c_xy."""
    return np.sum((v - v_hrov) * e_uh, axis=-1) <= cxy


# ------------------------------------------------------------------------- guidance
def los_nominal(p_usv, p_hrov, route_dir, u0, k_d, d_ref, u_min, u_max):
    """LOS nominal (paper §III-B.1): towards the HROV; route direction at d_xy = 0."""
    dx = np.asarray(p_hrov, float)[..., 0] - np.asarray(p_usv, float)[..., 0]
    dy = np.asarray(p_hrov, float)[..., 1] - np.asarray(p_usv, float)[..., 1]
    d_xy = np.hypot(dx, dy)
    route_dir = np.asarray(route_dir, float)
    heading = np.where(
        d_xy > 0, np.arctan2(dy, dx), np.arctan2(route_dir[..., 1], route_dir[..., 0])
    )
    speed = np.clip(u0 + k_d * (d_xy - d_ref), u_min, u_max)
    v = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    return v, heading, speed


def candidate_grid(heading_nom, n_psi, res_deg, u_min, u_max, n_u, side="starboard"):
    """Candidate headings (n_h,), speeds (n_u,), velocities (n_h, n_u, 2).

    docs/method.md §3, step 2.
    """
    if side == "starboard":
        j = np.arange(n_psi)
    else:
        j = np.arange(-(n_psi - 1), n_psi)
    headings = heading_nom - j * np.deg2rad(res_deg)
    if n_u > 1:
        speeds = u_min + (u_max - u_min) * np.arange(n_u) / (n_u - 1)
    else:
        speeds = np.array([u_min], float)
    vel = (
        speeds[None, :, None]
        * np.stack([np.cos(headings), np.sin(headings)], -1)[:, None, :]
    )
    return headings, speeds, vel


# ------------------------------------------------------------------------- checking
def assert_close(got, want, rtol=0.0, atol=0.0, what: str = "") -> None:
    """|got − want| ≤ atol + rtol·|want| elementwise (atol may be an array)."""
    got = np.asarray(got, float)
    want = np.asarray(want, float)
    err = np.abs(got - want)
    tol = np.asarray(atol, float) + rtol * np.abs(want)
    bad = ~(err <= tol)
    if np.any(bad):
        ratio = np.where(bad, err / np.where(tol > 0, tol, 1e-300), 0.0)
        i = np.unravel_index(np.argmax(ratio), ratio.shape)
        raise AssertionError(
            f"{what}: {int(bad.sum())} of {bad.size} values out of tolerance; "
            f"worst at {i}: got {got[i]!r}, want {want[i]!r}, |err| {err[i]:.3e}, "
            f"tol {np.broadcast_to(tol, bad.shape)[i]:.3e}"
        )
