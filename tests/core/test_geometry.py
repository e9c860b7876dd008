"""ttavo_jax.core.geometry vs the dense-sampling reference (docs/method.md §1-§2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from hypothesis import assume, given
from hypothesis import strategies as st

from ttavo_jax.core import geometry

signed_distance = jax.jit(jax.vmap(geometry.ellipse_signed_distance))
closest_point = jax.jit(jax.vmap(geometry.ellipse_closest_point))
REL_TOL = 1e-6  # docs/method.md §2: exact to 1e-6 relative


def _tolerance(points, a, b, ref_dist):
    """1e-6 relative, with an absolute floor of 1e-12 of the geometry's scale."""
    scale = np.maximum(np.maximum(a, b), np.linalg.norm(points, axis=-1))
    return REL_TOL * np.abs(ref_dist) + 1e-12 * scale


def _random_points(rng, n):
    """Points around ellipses with aspect ratios down to 1e-4, both orders of a, b.

    Categories: box around the ellipse, near the boundary (relative offsets
    1e-9..1e-1 along the radius), near the major/minor axes (the other coordinate
    1e-14..1e-3 of its semi-axis), near the centre, inside near the evolute cusp
    on the major axis (|x| ≈ (a² − b²)/a, |y| tiny), and far away.
    """
    scale = 10 ** rng.uniform(-2, 2, n)
    aspect = 10 ** rng.uniform(-4, 0, n)
    a, b = scale, scale * aspect
    swap = rng.random(n) < 0.5
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    major, minor = np.maximum(a, b), np.minimum(a, b)
    sign = lambda: rng.choice([-1.0, 1.0], n)  # noqa: E731
    t = rng.uniform(0, 2 * np.pi, n)
    boundary = np.stack([a * np.cos(t), b * np.sin(t)], -1)
    cats = [
        rng.uniform(-3, 3, (n, 2)) * major[:, None],
        boundary * (1 + sign() * 10 ** rng.uniform(-9, -1, n))[:, None],
        np.stack(
            [rng.uniform(-1.5, 1.5, n) * a, sign() * 10 ** rng.uniform(-14, -3, n) * b],
            -1,
        ),
        np.stack(
            [sign() * 10 ** rng.uniform(-14, -3, n) * a, rng.uniform(-1.5, 1.5, n) * b],
            -1,
        ),
        rng.uniform(-1, 1, (n, 2)) * 1e-3 * minor[:, None],
        rng.uniform(-1e3, 1e3, (n, 2)) * major[:, None],
    ]
    # Evolute cusp on the major axis, in the frame where the major axis is x.
    cusp = (major**2 - minor**2) / major
    along = sign() * cusp * (1 + rng.uniform(-1, 1, n) * 10 ** rng.uniform(-8, 0, n))
    across = sign() * 10 ** rng.uniform(-16, -1, n) * minor
    cats.append(
        np.where(
            swap[:, None], np.stack([across, along], -1), np.stack([along, across], -1)
        )
    )
    cat = rng.integers(0, len(cats), n)
    points = np.choose(cat[:, None], cats)
    return points, a, b, cat


def test_wrap_range_and_values(rng):
    angles = np.concatenate(
        [
            rng.uniform(-50, 50, 5000),
            np.pi * np.arange(-7, 8),
            np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.0, 2 * np.pi]),
        ]
    )
    got = np.asarray(geometry.wrap(angles))
    want = ref.wrap(angles)
    assert np.all((got > -np.pi) & (got <= np.pi))
    # Same angle (mod 2π), and equal to the reference away from the ±π seam.
    np.testing.assert_allclose(np.cos(got), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(np.sin(got), np.sin(angles), atol=1e-12)
    seam = np.abs(np.abs(want) - np.pi) < 1e-9
    np.testing.assert_allclose(got[~seam], want[~seam], atol=1e-12)
    assert float(geometry.wrap(-np.pi)) == np.pi
    assert float(geometry.wrap(np.pi)) == np.pi


def test_unit_and_to_body(rng):
    psi = rng.uniform(-10, 10, 1000)
    vec = rng.normal(size=(1000, 2)) * 10
    got = np.asarray(geometry.to_body(vec, psi))
    np.testing.assert_allclose(got, ref.to_body(vec, psi), atol=1e-12)
    u = np.asarray(geometry.unit(psi))
    np.testing.assert_allclose(u, np.stack([np.cos(psi), np.sin(psi)], -1), atol=0)
    # A vector along the heading is the body +x axis.
    np.testing.assert_allclose(
        np.asarray(geometry.to_body(3.0 * u, psi)),
        np.broadcast_to([3.0, 0.0], (1000, 2)),
        atol=1e-12,
    )


def test_obstacle_semi_axes():
    a, b = geometry.obstacle_semi_axes(jnp.array([12.0, 4.0]), jnp.array([7.0, 2.0]))
    ra, rb = ref.obstacle_semi_axes([12.0, 4.0], [7.0, 2.0])
    np.testing.assert_allclose(np.asarray(a), ra, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(b), rb, rtol=1e-15)


def test_signed_distance_vs_dense_sampling(rng):
    points, a, b, cat = _random_points(rng, 14000)
    want = ref.ellipse_signed_distance_dense(points, a, b)
    got = np.asarray(signed_distance(points, a, b))
    err = np.abs(got - want)
    tol = _tolerance(points, a, b, want)
    bad = err > tol
    worst = np.argmax(err / tol)
    assert not bad.any(), (
        f"{bad.sum()} of {len(bad)} points off by more than 1e-6 relative "
        f"(per category {np.bincount(cat[bad], minlength=7)}); worst: "
        f"p={points[worst]}, a={a[worst]}, b={b[worst]}, got {got[worst]!r}, "
        f"reference {want[worst]!r}"
    )
    # Sign (inside/outside) agrees wherever the distance is not round-off small.
    clear = np.abs(want) > tol
    assert np.all(np.sign(got[clear]) == np.sign(want[clear]))


def test_closest_point_on_ellipse(rng):
    points, a, b, _ = _random_points(rng, 4000)
    dist, foot = closest_point(points, a, b)
    dist, foot = np.asarray(dist), np.asarray(foot)
    level = (foot[:, 0] / a) ** 2 + (foot[:, 1] / b) ** 2
    np.testing.assert_allclose(level, 1.0, atol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(points - foot, axis=1),
        np.abs(dist),
        rtol=1e-12,
        atol=1e-14 * np.maximum(a, b).max(),
    )


def _closed_form_cases():
    """(point, a, b, exact signed distance) on the axes, at the centre, circles."""
    cases = []
    for major, minor in [(5.0, 2.0), (1.0, 1e-4), (3.0, 3.0), (1e3, 0.5)]:
        c = major**2 - minor**2
        for swap in (False, True):

            def put(x, y, d, swap=swap, major=major, minor=minor):
                pt = (y, x) if swap else (x, y)
                ab = (minor, major) if swap else (major, minor)
                cases.append((pt, *ab, d))

            put(0.0, 0.0, -minor)  # centre
            for s in (1.0, -1.0):
                put(s * 1.7 * major, 0.0, 0.7 * major)  # major axis, outside
                put(0.0, s * 2.5 * minor, 1.5 * minor)  # minor axis, outside
                put(0.0, s * 0.3 * minor, -0.7 * minor)  # minor axis, inside
                put(s * major, 0.0, 0.0)  # vertices
                put(0.0, s * minor, 0.0)
                for frac in (0.1, 0.5, 0.9, 0.999):
                    x = frac * major
                    if c > 0 and x < c / major:  # foot leaves the axis
                        d = -minor * np.sqrt(1 - x * x / c)
                    else:
                        d = -(major - x)
                    put(s * x, 0.0, d)
    return cases


def test_signed_distance_closed_forms():
    cases = _closed_form_cases()
    pts = np.array([c[0] for c in cases])
    a = np.array([c[1] for c in cases])
    b = np.array([c[2] for c in cases])
    want = np.array([c[3] for c in cases])
    got = np.asarray(signed_distance(pts, a, b))
    ref.assert_close(got, want, 1e-9, 1e-12 * np.maximum(a, b), "closed forms")
    # The dense reference agrees with the closed forms (the reference is sound).
    ref.assert_close(
        ref.ellipse_signed_distance_dense(pts, a, b),
        want,
        1e-9,
        1e-12 * np.maximum(a, b),
        "reference vs closed forms",
    )


def test_circle_distance(rng):
    n = 3000
    r = 10 ** rng.uniform(-2, 2, n)
    pts = rng.normal(size=(n, 2)) * r[:, None] * 10 ** rng.uniform(-3, 1, n)[:, None]
    got = np.asarray(signed_distance(pts, r, r))
    want = np.linalg.norm(pts, axis=1) - r
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * r.max())


@pytest.mark.parametrize("radius", [3.0, 0.5, 0.2, 0.01, 1e-3, 1e-4, 0.7, 1.1])
def test_circle_centre_jit(radius):
    """Centre of a circle (and 1e-17·r from it): signed distance −r, jit or not."""
    points = np.array([[0.0, 0.0], [1e-17 * radius, 0.0], [0.0, 1e-17 * radius]])
    r = np.full(3, radius)
    eager = [float(geometry.ellipse_signed_distance(p, radius, radius)) for p in points]
    jitted = jax.jit(geometry.ellipse_signed_distance)
    single = [float(jitted(p, radius, radius)) for p in points]
    batched = np.asarray(signed_distance(points, r, r))
    got = np.concatenate([eager, single, batched])
    ref.assert_close(got, np.full(9, -radius), 1e-12, 0.0, "eager | jit | jit(vmap)")


def test_obstacle_signed_distance_rotated(rng):
    n = 3000
    length = rng.uniform(0.5, 200, n)
    beam = length * 10 ** rng.uniform(-3, 0, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    centre = rng.uniform(-100, 100, (n, 2))
    point = centre + rng.normal(size=(n, 2)) * length[:, None]
    fn = jax.jit(jax.vmap(geometry.obstacle_signed_distance))
    got = np.asarray(fn(point, centre, psi, length, beam))
    a, b = ref.obstacle_semi_axes(length, beam)
    body = ref.to_body(point - centre, psi)
    want = ref.ellipse_signed_distance_dense(body, a, b)
    np.testing.assert_allclose(got, want, rtol=REL_TOL, atol=1e-11 * length.max())


def test_safe_norm_gradient_at_zero():
    g = jax.grad(geometry.safe_norm)(jnp.zeros(2))
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(
        np.asarray(jax.grad(geometry.safe_norm)(jnp.array([3.0, 4.0]))), [0.6, 0.8]
    )


finite = dict(allow_nan=False, allow_infinity=False)


@given(
    a=st.floats(1e-3, 1e3, **finite),
    log_aspect=st.floats(-4, 0, **finite),
    swap=st.booleans(),
    u=st.sampled_from([0.0, 1e-12, 1e-6, 0.3, 0.999999, 1.0, 1.000001, 2.0, -1.0]),
    v=st.sampled_from([0.0, -1e-12, 1e-8, 0.5, 1.0, 3.0, -2.0]),
)
def test_signed_distance_edge_points(a, log_aspect, swap, u, v):
    """Points on/near the axes, centre, vertices, with a < b and a > b."""
    # The exact centre of a circle is test_circle_centre_jit (a reported kernel bug).
    assume(not (u == 0.0 and v == 0.0 and log_aspect == 0.0))
    b = a * 10**log_aspect
    if swap:
        a, b = b, a
    point = np.array([[u * a, v * b]])
    got = float(signed_distance(point, np.array([a]), np.array([b]))[0])
    want = float(ref.ellipse_signed_distance_dense(point, a, b)[0])
    tol = float(_tolerance(point, np.array([a]), np.array([b]), np.array([want]))[0])
    assert abs(got - want) <= tol, (got, want)
