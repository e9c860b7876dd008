"""ttavo_jax.core.envelope vs the focal definition and a literal r_disc.

docs/method.md §2.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from hypothesis import given
from hypothesis import strategies as st

from ttavo_jax.core import envelope

spheroids = jax.jit(jax.vmap(envelope.tether_spheroid))
shape_matrices = jax.jit(jax.vmap(lambda s: s.shape_matrix()))


def random_geometry(rng, n, over_frac=0.0, vertical_frac=0.05):
    """USV near the surface, HROV 0-40 m away horizontally and 1-40 m deep.

    L = d·(1.0001…3) (log-uniform), or L = d·(0.5…1) for ``over_frac`` of the cases.
    """
    p_u = np.zeros((n, 3))
    p_u[:, :2] = rng.uniform(-20, 20, (n, 2))
    off_surface = rng.random(n) < 0.2
    p_u[:, 2] = np.where(off_surface, rng.uniform(-0.5, 0.5, n), 0.0)
    rad = rng.uniform(0, 40, n)
    rad[rng.random(n) < vertical_frac] = 0.0
    bearing = rng.uniform(-np.pi, np.pi, n)
    p_h = p_u + np.stack(
        [rad * np.cos(bearing), rad * np.sin(bearing), -rng.uniform(1, 40, n)], -1
    )
    d = np.linalg.norm(p_h - p_u, axis=1)
    length = d * 10 ** rng.uniform(np.log10(1.0001), np.log10(3.0), n)
    over = rng.random(n) < over_frac
    length = np.where(over, d * rng.uniform(0.5, 1.0, n), length)
    return p_u, p_h, length


def kernel_spheroid(p_u, p_h, length):
    sph = spheroids(p_u, p_h, length)
    return sph, np.asarray(shape_matrices(sph))


# ------------------------------------------------------------------- the ellipsoid
def test_spheroid_vs_reference(rng):
    p_u, p_h, length = random_geometry(rng, 3000, over_frac=0.2)
    sph, shape = kernel_spheroid(p_u, p_h, length)
    want = ref.spheroid(p_u, p_h, length)
    ref.assert_close(sph.center, want["center"], 0, 1e-12, "center")
    ref.assert_close(sph.axis, want["axis"], 0, 1e-12, "axis")
    ref.assert_close(sph.a, want["a"], 1e-12, 0, "a")
    ref.assert_close(sph.b, want["b"], 1e-9, 1e-12, "b")
    ref.assert_close(sph.focal_distance, want["d"], 1e-12, 0, "d")
    assert np.array_equal(np.asarray(sph.overstretched), want["overstretched"])
    ok = ~want["overstretched"]
    norm = np.abs(want["A"]).max(axis=(1, 2), keepdims=True)
    ref.assert_close(shape[ok], want["A"][ok], 0, 1e-9 * norm[ok], "A_tet")


def test_degenerate_spheroids():
    """L ≤ d: a = d/2, b = 1e-6, flagged, finite; d = 0: a sphere of radius L/2."""
    p_u = np.zeros((4, 3))
    p_h = np.array([[3.0, 4.0, -12.0], [3.0, 4.0, -12.0], [0, 0, 0], [0, 0, -15.0]])
    length = np.array([10.0, 13.0, 8.0, 15.0])  # over, exactly d, d = 0, exactly d
    sph, shape = kernel_spheroid(p_u, p_h, length)
    for leaf in jax.tree_util.tree_leaves(sph):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    assert np.all(np.isfinite(shape))
    np.testing.assert_array_equal(np.asarray(sph.overstretched), [1, 1, 0, 1])
    np.testing.assert_allclose(np.asarray(sph.a), [6.5, 6.5, 4.0, 7.5])
    np.testing.assert_allclose(np.asarray(sph.b), [1e-6, 1e-6, 4.0, 1e-6])
    np.testing.assert_allclose(shape[2], np.eye(3) / 16.0, atol=1e-15)
    # The segment between the foci is inside the degenerate envelope, its
    # prolongation is not. With b = 1e-6 m the form has condition number
    # (a/b)² ~ 1e13, so q near the tips carries ~1e-2 of round-off.
    t = np.linspace(0, 1, 101)[:, None]
    for k in (0, 1, 3):
        seg = p_u[k] + t * (p_h[k] - p_u[k])
        q = ref.quadratic_form(seg, np.asarray(sph.center[k]), shape[k])
        assert q[1:-1].max() < 1 and q.max() <= 1 + 1e-2
        beyond = p_h[k] + 0.01 * (p_h[k] - p_u[k])
        assert ref.quadratic_form(beyond, np.asarray(sph.center[k]), shape[k]) > 1


def _polylines(rng, p_u, p_h, length, n_vertices, taut_frac=0.3, smooth=False):
    """Random curves p_USV → p_HROV of total length ≤ L, as (n, K, 3) vertex arrays.

    Vertices are points of the chord displaced by random (or sinusoidal, for
    ``smooth``) offsets scaled by t; t is found by bisection so that the length
    equals d + u·(L − d), u ∈ (0, 1] (u = 1 for ``taut_frac`` of the curves).
    """
    n = len(length)
    d = np.linalg.norm(p_h - p_u, axis=1)
    if smooth:
        s = np.linspace(0, 1, n_vertices)
        coef = rng.normal(size=(n, 4, 3)) / np.arange(1, 5)[None, :, None]
        dev = np.einsum(
            "nkc,ks->nsc", coef, np.sin(np.pi * np.outer(np.arange(1, 5), s))
        )
    else:
        s = np.concatenate([[0.0], np.sort(rng.random(n_vertices - 2)), [1.0]])
        dev = rng.normal(size=(n, n_vertices, 3))
        dev[:, [0, -1]] = 0.0
    chord = p_u[:, None] + s[None, :, None] * (p_h - p_u)[:, None]
    u = np.where(rng.random(n) < taut_frac, 1.0, rng.random(n))
    target = d + u * (length - d)

    def curve_length(t):
        pts = chord + t[:, None, None] * dev
        return np.linalg.norm(np.diff(pts, axis=1), axis=-1).sum(axis=1)

    lo, hi = np.zeros(n), np.ones(n)
    for _ in range(60):
        hi = np.where(curve_length(hi) < target, 2 * hi, hi)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        too_long = curve_length(mid) > target
        hi, lo = np.where(too_long, mid, hi), np.where(too_long, lo, mid)
    return chord + lo[:, None, None] * dev


def _densify(vertices, per_segment=8):
    t = np.linspace(0, 1, per_segment, endpoint=False)[None, None, :, None]
    a, b = vertices[:, :-1, None], vertices[:, 1:, None]
    pts = (a + t * (b - a)).reshape(vertices.shape[0], -1, 3)
    return np.concatenate([pts, vertices[:, -1:]], axis=1)


@pytest.mark.parametrize("smooth", [False, True])
def test_envelope_contains_random_curves(rng, smooth):
    n = 3000
    p_u, p_h, length = random_geometry(rng, n)
    verts = _polylines(rng, p_u, p_h, length, 64 if smooth else 7, smooth=smooth)
    pts = _densify(verts, 2 if smooth else 8)
    sph, shape = kernel_spheroid(p_u, p_h, length)
    centre = np.asarray(sph.center)[:, None]
    q = ref.quadratic_form(pts, centre, shape[:, None])
    fsum = ref.focal_sum(pts, p_u[:, None], p_h[:, None])
    total = np.linalg.norm(np.diff(verts, axis=1), axis=-1).sum(axis=1)
    assert np.all(total <= length * (1 + 1e-12))  # the generator is sound
    assert np.all(fsum <= length[:, None] * (1 + 1e-12))  # definition (tether_ellipse)
    assert q.max() <= 1 + 1e-9, f"curve point outside the envelope: q = {q.max()}"


def test_envelope_is_tight(rng):
    """Points with |x−f1| + |x−f2| = L have q = 1; inside/outside agree elsewhere."""
    n = 3000
    p_u, p_h, length = random_geometry(rng, n)
    sph, shape = kernel_spheroid(p_u, p_h, length)
    centre = np.asarray(sph.center)
    # Taut two-segment curves: the kink lies on the surface.
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # |p_u + s·e − p_h| = L − s  ⇒  s = (L² − d²) / (2 (L − e·(p_h − p_u))).
    delta = p_h - p_u
    s = (length**2 - np.sum(delta**2, 1)) / (
        2 * (length - np.sum(direction * delta, 1))
    )
    kink = p_u + s[:, None] * direction
    ref.assert_close(ref.focal_sum(kink, p_u, p_h), length, 1e-12, 0, "generator")
    q = ref.quadratic_form(kink, centre, shape)
    ref.assert_close(q, np.ones(n), 0, 1e-9, "q on the surface")
    # Random points of the bounding box: q ≤ 1 iff the focal sum is ≤ L.
    box = centre[:, None] + rng.uniform(-0.6, 0.6, (n, 64, 3)) * length[:, None, None]
    qb = ref.quadratic_form(box, centre[:, None], shape[:, None])
    fb = ref.focal_sum(box, p_u[:, None], p_h[:, None]) / length[:, None]
    clear = np.abs(fb - 1) > 1e-8
    assert np.array_equal((qb <= 1)[clear], (fb <= 1)[clear])


finite = dict(allow_nan=False, allow_infinity=False)


@given(
    depth=st.floats(0.5, 60, **finite),
    horizontal=st.floats(0, 80, **finite),
    bearing=st.floats(-np.pi, np.pi, **finite),
    slack=st.floats(1e-4, 3.0, **finite),
    seed=st.integers(0, 2**32 - 1),
)
def test_envelope_contains_curves_property(depth, horizontal, bearing, slack, seed):
    rng = np.random.default_rng(seed)
    p_u = np.zeros((1, 3))
    p_h = np.array(
        [[horizontal * np.cos(bearing), horizontal * np.sin(bearing), -depth]]
    )
    length = np.linalg.norm(p_h - p_u, axis=1) * (1 + slack)
    verts = _polylines(rng, p_u, p_h, length, 5, taut_frac=0.5)
    pts = _densify(verts)
    sph = envelope.tether_spheroid(p_u[0], p_h[0], length[0])
    q = ref.quadratic_form(
        pts[0], np.asarray(sph.center), np.asarray(sph.shape_matrix())
    )
    assert q.max() <= 1 + 1e-9


# ------------------------------------------------------------------ cross-sections
cross_sections = jax.jit(jax.vmap(envelope.cross_section))


def _section_inputs(rng, n, k=8):
    p_u, p_h, length = random_geometry(rng, n, vertical_frac=0.1)
    want_sph = ref.spheroid(p_u, p_h, length)
    extent = np.sqrt(want_sph["A_inv"][:, 2, 2])  # vertical half-extent of the body
    cz = want_sph["center"][:, 2]
    depth = cz[:, None] + extent[:, None] * rng.uniform(-1.3, 1.3, (n, k))
    return p_u, p_h, length, depth, want_sph


def test_cross_section_vs_reference(rng):
    p_u, p_h, length, depth, want_sph = _section_inputs(rng, 3000)
    sph, _ = kernel_spheroid(p_u, p_h, length)
    got = cross_sections(sph, p_u[:, :2], depth)
    want = ref.cross_section(want_sph, p_u[:, :2], depth)
    scale = np.broadcast_to(length[:, None], depth.shape)
    # The reference's e₁ (projection of the axis) is principal: e₁ᵀ S e₂ = 0.
    ref.assert_close(want["off_diagonal"], 0, 0, 1e-9 * scale**2, "reference e1")
    clear = np.abs(want["rho"]) > 1e-10
    assert np.array_equal(np.asarray(got.nonempty)[clear], want["nonempty"][clear])
    ne = want["nonempty"] & clear
    ref.assert_close(np.asarray(got.s1)[ne], want["s1"][ne], 0, 1e-9 * scale[ne], "s1")
    ref.assert_close(np.asarray(got.s2)[ne], want["s2"][ne], 0, 1e-9 * scale[ne], "s2")
    assert np.all(np.asarray(got.s1)[ne] >= np.asarray(got.s2)[ne] - 1e-12)
    ref.assert_close(
        np.asarray(got.center)[ne],
        want["center"][ne],
        0,
        1e-9 * scale[ne][:, None],
        "m",
    )
    ref.assert_close(
        np.asarray(got.offset)[ne], want["offset"][ne], 0, 1e-9 * scale[ne], "offset"
    )
    ref.assert_close(np.asarray(got.major_dir)[ne], want["e1"][ne], 0, 1e-9, "e1")
    # The offset is the whole of m − p_USV: it is parallel to e₁.
    rel = np.asarray(got.center) - p_u[:, None, :2]
    e1 = np.asarray(got.major_dir)
    perp = rel[..., 0] * e1[..., 1] - rel[..., 1] * e1[..., 0]
    ref.assert_close(perp[ne], 0, 0, 1e-9 * scale[ne], "m − p_USV ∥ e1")
    empty = ~want["nonempty"] & clear
    assert np.all(np.asarray(got.s1)[empty] == 0) and np.all(
        np.asarray(got.s2)[empty] == 0
    )


@pytest.mark.parametrize("n_theta", [360, 7, 1])
def test_boundary_points_on_the_envelope(rng, n_theta):
    p_u, p_h, length, depth, want_sph = _section_inputs(rng, 600, k=6)
    sph, shape = kernel_spheroid(p_u, p_h, length)
    sec = cross_sections(sph, p_u[:, :2], depth)
    q_xy = np.asarray(jax.vmap(envelope.boundary_points, (0, None))(sec, n_theta))
    n, k = depth.shape
    pts = np.concatenate(
        [q_xy, np.broadcast_to(depth[:, :, None, None], (n, k, n_theta, 1))], -1
    )
    want = ref.cross_section(want_sph, p_u[:, :2], depth)
    ne = want["nonempty"] & (want["rho"] > 1e-6)
    theta = 2 * np.pi * np.arange(n_theta) / n_theta
    ref.assert_close(
        q_xy[ne], ref.section_points(want, theta)[ne], 0, 1e-9 * length.max(), "q_j"
    )
    centre = np.asarray(sph.center)[:, None, None]
    form = ref.quadratic_form(pts, centre, shape[:, None, None])
    ref.assert_close(form[ne], 1.0, 0, 1e-8, "(x−c)ᵀA(x−c) at the boundary")
    fsum = ref.focal_sum(pts, p_u[:, None, None], p_h[:, None, None])
    ref.assert_close(
        fsum[ne], np.broadcast_to(length[:, None, None], fsum.shape)[ne], 1e-9, 0, "Σ"
    )
    # Slightly inside / outside along the section's own radius.
    m = np.asarray(sec.center)[:, :, None, :]
    for factor, inside in ((1 - 1e-5, True), (1 + 1e-5, False)):
        xy = m + factor * (q_xy - m)
        x = np.concatenate([xy, pts[..., 2:]], -1)
        f = ref.focal_sum(x, p_u[:, None, None], p_h[:, None, None])
        is_in = f <= length[:, None, None]
        assert np.all(is_in[ne] == inside)


def test_single_point_sections_are_nonempty():
    """ρ = 0 exactly: a single point, counted as non-empty (also in r_disc)."""
    cases = [
        # (p_usv, p_hrov, L, depth, expected centre)
        ((0, 0, 0), (0, 0, -4), 6.0, -5.0, (0, 0)),  # vertical, bottom
        ((0, 0, 0), (0, 0, -4), 6.0, 1.0, (0, 0)),  # vertical, top
        ((0, 0, 0), (10, 0, 0), 12.5, -3.75, (5, 0)),  # horizontal, bottom
        ((0, 0, 0), (10, 0, 0), 12.5, 3.75, (5, 0)),  # horizontal, top
        ((2, 1, 0), (2, 1, -6), 10.0, -8.0, (2, 1)),
    ]
    for p_u, p_h, length, z, m in cases:
        cz = (p_u[2] + p_h[2]) / 2
        p_u, p_h = np.array(p_u, float), np.array(p_h, float)
        sph = envelope.tether_spheroid(p_u, p_h, length)
        sec = envelope.cross_section(sph, p_u[:2], jnp.array([z]))
        assert bool(sec.nonempty[0]), (p_u, p_h, length, z)
        np.testing.assert_allclose(np.asarray(sec.s1), 0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(sec.center[0]), m, atol=1e-12)
        beyond = z + 1e-9 * np.sign(z - cz)
        assert not bool(
            envelope.cross_section(sph, p_u[:2], jnp.array([beyond])).nonempty[0]
        )
    # r_disc: USV at z = 5 over an HROV at z = 1 with L = 6 touches z = 0 in one
    # point; layers z = 0, −1, −2 (D = 2, N_z = 3): only z = 0 is non-empty.
    r = envelope.disc_radius(
        jnp.array([0.0, 0.0, 5.0]),
        jnp.array([0.0, 0.0, 1.0]),
        6.0,
        jnp.array([2.0]),
        1.0,
        0.5,
        n_layers=3,
        n_theta=12,
    )
    np.testing.assert_allclose(np.asarray(r), [1.0])  # 0 + δ_samp, not r_safe = 0.5


def test_sections_empty_outside_the_body():
    sph = envelope.tether_spheroid(jnp.zeros(3), jnp.array([8.0, 0.0, -15.0]), 22.5)
    want = ref.spheroid(np.zeros(3), np.array([8.0, 0.0, -15.0]), 22.5)
    half = np.sqrt(want["A_inv"][2, 2])
    cz = want["center"][2]
    z = cz + half * np.array([-1.001, -1.0 - 1e-9, -0.999, 0.0, 0.999, 1 + 1e-9, 1.5])
    sec = envelope.cross_section(sph, jnp.zeros(2), jnp.asarray(z))
    np.testing.assert_array_equal(np.asarray(sec.nonempty), [0, 0, 1, 1, 1, 0, 0])


# -------------------------------------------------------------------------- r_disc
def test_layer_depths():
    draft = np.array([2.0, 1.0, 1.5, 0.0])
    for n in (2, 3, 10):
        got = np.asarray(envelope.layer_depths(jnp.asarray(draft), n))
        ref.assert_close(got, ref.layer_depths(draft, n), 0, 1e-15, f"N_z={n}")
        assert np.all(got[:, 0] == 0) and np.allclose(got[:, -1], -draft)


def _disc_inputs(rng, g, n_obs=3, over_frac=0.1):
    p_u, p_h, length = random_geometry(rng, g, over_frac=over_frac)
    drafts = np.where(
        rng.random((g, n_obs)) < 0.7,
        rng.uniform(0.2, 4, (g, n_obs)),
        rng.uniform(4, 40, (g, n_obs)),
    )
    margin = rng.uniform(0, 2, g)
    safety = np.where(rng.random(g) < 0.5, rng.uniform(0, 1, g), rng.uniform(1, 15, g))
    return p_u, p_h, length, drafts, margin, safety


def _fragile(p_u, p_h, length, drafts, margin, safety, n_layers):
    """(G, N) bool: some layer of obstacle i has |ρ| < 1e-9 (tangent section)."""
    sph = ref.spheroid(p_u, p_h, length)
    g, n = drafts.shape
    depths = ref.layer_depths(drafts, n_layers).reshape(g, n * n_layers)
    rho = ref.cross_section(sph, p_u[:, :2], depths)["rho"]
    return (np.abs(rho) < 1e-9).reshape(g, n, n_layers).any(axis=-1)


def _kernel_disc(p_u, p_h, length, drafts, margin, safety, n_layers, n_theta, mode):
    fn = jax.jit(
        jax.vmap(
            lambda *x: envelope.disc_radius(
                *x, n_layers=n_layers, n_theta=n_theta, mode=mode
            )
        )
    )
    return np.asarray(fn(p_u, p_h, length, drafts, margin, safety))


@pytest.mark.parametrize(
    "n_layers, n_theta",
    [(10, 360), (10, 7), (10, 9), (10, 1), (10, 2), (10, 4), (2, 360), (3, 9), (17, 5)],
)
def test_disc_radius_sampled_matches_literal(rng, n_layers, n_theta):
    args = _disc_inputs(rng, 600)
    got = _kernel_disc(*args, n_layers, n_theta, "sampled")
    want = ref.disc_radius_literal(*args, n_layers, n_theta)
    p_u, p_h, length = args[:3]
    ok = length > np.linalg.norm(p_h - p_u, axis=1)  # the 1e-9 claim: proper bodies
    ref.assert_close(got[ok], want[ok], 1e-9, 0, "r_disc sampled")
    # Over-stretched (b = 1e-6 m) bodies: finite and ≥ r_safe; equal to ~1e-5 m
    # except where a layer is tangent to the needle within round-off (|ρ| < 1e-9,
    # e.g. the USV's own layer: the USV is the needle's tip), where emptiness is
    # decided by the last bit.
    assert np.all(np.isfinite(got)) and np.all(got >= args[5][:, None])
    robust = ~ok[:, None] & ~_fragile(*args, n_layers)
    assert robust.sum() > 10
    ref.assert_close(got[robust], want[robust], 0, 1e-5, "r_disc over-stretched")
    # The geometry matters (the test is not dominated by r_safe).
    assert np.mean(want > args[5][:, None]) > 0.5


@pytest.mark.parametrize("n_layers", [2, 10])
def test_disc_radius_exact_is_true_maximum(rng, n_layers):
    args = _disc_inputs(rng, 12, n_obs=2, over_frac=0.0)
    exact = _kernel_disc(*args, n_layers, 360, "exact")
    dense = ref.disc_radius_dense(*args, n_layers, n_samples=100_000)
    ref.assert_close(exact, dense, 1e-9, 0, "r_disc exact vs dense")
    for n_theta in (360, 7, 9, 1):
        sampled = _kernel_disc(*args, n_layers, n_theta, "sampled")
        assert np.all(exact >= sampled - 1e-12)


@pytest.mark.parametrize("n_theta", [360, 7, 9, 2])
def test_disc_radius_exact_never_smaller(rng, n_theta):
    args = _disc_inputs(rng, 400_000 // n_theta if n_theta > 100 else 4000)
    exact = _kernel_disc(*args, 10, n_theta, "exact")
    sampled = _kernel_disc(*args, 10, n_theta, "sampled")
    assert np.all(exact >= sampled - 1e-12 * np.abs(sampled))
    literal = ref.disc_radius_literal(*args, 10, n_theta)
    p_u, p_h, length = args[:3]
    ok = length > np.linalg.norm(p_h - p_u, axis=1)
    assert np.all(exact[ok] >= literal[ok] * (1 - 1e-12))
    robust = ~ok[:, None] & ~_fragile(*args, 10)
    assert np.all(exact[robust] >= literal[robust] - 1e-5)
