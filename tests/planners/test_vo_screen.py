"""The VO screen of the batch engine (docs/method.md §2, "VO screening").

``geometry.endpoint_bounds`` is checked against the dense float64 brute force of
tests/reference.py; ``vo.screened_forbidden`` against the exact per-candidate
decision ``vo.obstacle_forbidden`` (the reference planner's), on random geometry and
on cases built so that the end-point distance sits within millimetres of the
threshold, in float32 and float64.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref

from ttavo_jax.core import geometry
from ttavo_jax.core.types import Config, Params
from ttavo_jax.planners.tta_vo import vo

CONFIG = Config()


def _outside_points(rng, n):
    """Points outside ellipses of aspect ratio 1–10, 0–30 semi-axes away."""
    a = rng.uniform(2.0, 60.0, n)
    b = a / rng.uniform(1.0, 10.0, n)
    swap = rng.random(n) < 0.3
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    t = rng.uniform(0, 2 * np.pi, n)
    normal = np.stack([np.cos(t) / a, np.sin(t) / b], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    scale = np.maximum(a, b)
    dist = scale * rng.choice([1e-3, 0.1, 1.0, 30.0], n) * rng.random(n)
    foot = np.stack([a * np.cos(t), b * np.sin(t)], -1)
    return foot + dist[:, None] * normal, a, b, dist


def test_endpoint_bounds_bracket_the_distance():
    rng = np.random.default_rng(11)
    p, a, b, built = _outside_points(rng, 4000)
    truth = ref.ellipse_signed_distance_dense(p, a, b)
    np.testing.assert_allclose(truth, built, atol=1e-7 * np.max(a))  # construction
    with jax.enable_x64(True):
        lower, upper = jax.jit(geometry.endpoint_bounds)(p[:, 0], p[:, 1], a, b)
    lower, upper = np.asarray(lower), np.asarray(upper)
    scale = np.maximum(a, b)
    assert np.all(lower <= truth + 1e-9 * scale)
    assert np.all(upper >= truth - 1e-9 * scale)
    # one Newton step: the gap is small where it matters (within a few semi-axes)
    near = truth < 3 * scale
    assert np.median((upper - lower)[near] / scale[near]) < 1e-4


def test_endpoint_bounds_float32_within_slack():
    rng = np.random.default_rng(12)
    p, a, b, _ = _outside_points(rng, 4000)
    keep = np.hypot(*p.T) < 400.0  # the VO's range: T_h·relative speed + risk distance
    p, a, b = p[keep], a[keep], b[keep]
    truth = ref.ellipse_signed_distance_dense(p, a, b)
    args = (jnp.asarray(x, jnp.float32) for x in (p[:, 0], p[:, 1], a, b))
    lower, upper = jax.jit(geometry.endpoint_bounds)(*args)
    slack = vo.SCREEN_SLACK + 1e-5 * np.abs(p).sum(-1)
    assert np.all(np.asarray(lower) <= truth + slack)
    assert np.all(np.asarray(upper) >= truth - slack)


def _pair_cases(rng, n, dtype, tight: bool):
    """One obstacle and n candidates; ``tight``: r_disc set so that the end-point
    distance is within ±3 mm of r_disc + vo_margin."""
    a = rng.uniform(3.0, 40.0, n)
    b = a / rng.uniform(1.5, 6.0, n)
    r0 = rng.uniform(-60, 60, (n, 2))
    v_obs = rng.uniform(-3, 3, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    v = rng.uniform(-1.5, 1.5, (n, 2))
    r_disc = rng.uniform(0.5, 15.0, n)
    params = Params()
    if tight:
        c, s = np.cos(heading), np.sin(heading)
        w = v - v_obs
        w_body = np.stack([c * w[:, 0] + s * w[:, 1], -s * w[:, 0] + c * w[:, 1]], -1)
        end = r0 + float(params.horizon) * w_body
        sd_end = ref.ellipse_signed_distance_dense(end, a, b)
        r_disc = sd_end - CONFIG.vo_margin + rng.uniform(-3e-3, 3e-3, n)
        ok = r_disc > 0.1
        a, b, r0, v_obs, heading, v, r_disc = (
            x[ok] for x in (a, b, r0, v_obs, heading, v, r_disc)
        )
    sd0 = ref.ellipse_signed_distance_dense(r0, a, b)
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return tuple(map(cast, (r0, a, b, sd0, r_disc, v_obs, heading, v[:, 0], v[:, 1])))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("tight", [False, True])
def test_screen_decides_as_the_exact_test(dtype, tight):
    rng = np.random.default_rng(5 + tight)
    with jax.enable_x64(dtype == jnp.float64):
        case = _pair_cases(rng, 20000, dtype, tight)
        params = jax.tree.map(lambda x: jnp.asarray(x, dtype), Params())

        def both(*case):
            g, vx, vy = vo.PairGeometry(*case[:7]), case[7], case[8]
            screened = vo.screened_forbidden(CONFIG, params, g, vx, vy)
            exact = vo.obstacle_forbidden(CONFIG, params, g, vx, vy)[0]
            return screened, exact

        (forb, undecided), exact = jax.jit(jax.vmap(both))(*case)
    forb, undecided, exact = map(np.asarray, (forb, undecided, exact))
    decided = ~undecided
    assert np.array_equal(forb[decided], exact[decided])
    assert forb.size > 5000
    if tight:
        # the cases within the slack are deferred to the exact test (the others of
        # this set are decided by the segment's other terms, or outside the slack)
        assert undecided.mean() > 0.1
    else:
        assert undecided.mean() < 0.01
        assert 0.05 < exact.mean() < 0.95  # both outcomes are exercised


def test_screen_applies_only_where_it_is_exact():
    assert vo.screen_applies(Config())
    assert not vo.screen_applies(Config(emergency="max-clearance"))
    assert not vo.screen_applies(Config(vo_newton_iterations=1))
    assert not vo.screen_applies(Config(vo_bisections=2))
