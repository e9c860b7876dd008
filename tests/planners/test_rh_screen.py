"""rh-search's domain screen (planners/rh_search/screen.py, docs/rh_search.md).

* ``screen.radius_bounds`` brackets each obstacle's sampled tether radius (the
  float64 literal reference of tests/reference.py, its own draft's layers) and the
  exact-mode one, and is tight;
* ``screen.domain_bounds`` brackets d_bd = sd − r_disc (dense float64 references);
* ``screen.domain_minima`` gives the full computation's d_bd,min (every triple with
  the metrics' code, as the unscreened search did) where it is ≤ the cap (per
  obstacle) or where it is a candidate's minimum, and stays above them elsewhere, in
  float32 and float64;
* ``screen._prefix_count`` is the running count of the mask the exact stage searches.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from conftest import make_state, random_states

from ttavo_jax.core.envelope import disc_radius, tether_radius
from ttavo_jax.core.metrics import step_metrics
from ttavo_jax.core.types import Config, Obstacles, Params
from ttavo_jax.core.vehicles import obstacles_at
from ttavo_jax.planners.rh_search import screen

CONFIG = Config(planner="rh-search")


def _foci(rng, g):
    """USV at the surface, HROV 0–80 m away and 5–25 m deep, L from 0.8 to 1.6 d_UH."""
    usv = np.zeros((g, 3))
    usv[:, :2] = rng.uniform(-50, 50, (g, 2))
    bearing = rng.uniform(-np.pi, np.pi, g)
    d_xy = rng.uniform(0, 80, g) * (rng.random(g) > 0.05)
    hrov = usv + np.stack(
        [d_xy * np.cos(bearing), d_xy * np.sin(bearing), -rng.uniform(5, 25, g)], -1
    )
    d3 = np.linalg.norm(hrov - usv, axis=-1)
    length = d3 * rng.uniform(0.8, 1.6, g)
    return usv, hrov, length, d_xy


def test_radius_bounds_bracket_the_tether_radius():
    rng = np.random.default_rng(31)
    g, n = 400, 3
    usv, hrov, length, d_xy = _foci(rng, g)
    drafts = rng.uniform(0.3, 3.0, (g, n))
    params = Params.create(jnp.float64)
    margin, safe = float(params.sampling_margin), float(params.usv_safety_radius)
    want = ref.disc_radius_literal(
        usv, hrov, length, drafts, np.full(g, margin), np.full(g, safe), 10, 360
    )
    with jax.enable_x64(True):
        lower, upper = jax.jit(screen.radius_bounds)(
            params,
            d_xy[:, None],
            usv[:, 2:],
            hrov[:, 2:],
            length[:, None],
            drafts,  # each obstacle's own layers
        )
        exact_mode = jax.vmap(
            lambda u, h, ln, d: disc_radius(u, h, ln, d, margin, safe, 10, 360, "exact")
        )(usv, hrov, length, drafts)
    lower, upper = np.asarray(lower), np.asarray(upper)
    tol = 1e-7  # m, float64 round-off (the bounds are attained)
    assert np.all(lower <= want + tol) and np.all(want <= upper + tol)
    assert np.all(np.asarray(exact_mode) <= upper + tol)
    assert np.mean(upper - lower) < 0.1  # m; 1.5 m with the top layer alone below
    assert np.any(lower > safe)  # the lower bound is more than r_safe somewhere


def _obstacle_cases(rng, m):
    """(m,) points and obstacles 0–60 m apart (points inside some domains)."""
    point = rng.uniform(-60, 60, (m, 2))
    centre = point + rng.uniform(-1, 1, (m, 2)) * rng.choice([3.0, 15.0, 60.0], (m, 1))
    heading = rng.uniform(-np.pi, np.pi, m)
    length = rng.uniform(4.0, 30.0, m)
    beam = length / rng.uniform(2.5, 4.0, m)
    return point, centre, heading, length, beam


def test_domain_bounds_bracket_d_bd():
    """Against the dense float64 signed distance and the literal tether radius."""
    rng = np.random.default_rng(32)
    m = 600
    point, centre, heading, length, beam = _obstacle_cases(rng, m)
    usv, hrov, tether, _ = _foci(rng, m)
    hrov[:, :2] += point - usv[:, :2]
    hrov[:, 2] = -15.0  # one observed depth and draft (the bounds' inputs per scenario)
    usv[:, :2] = point
    draft = np.full(m, 2.2)
    a, b = ref.obstacle_semi_axes(length, beam)
    sd = ref.ellipse_signed_distance_dense(ref.to_body(point - centre, heading), a, b)
    params = Params.create(jnp.float64)
    r = ref.disc_radius_literal(
        usv,
        hrov,
        tether,
        draft[:, None],
        np.full(m, float(params.sampling_margin)),
        np.full(m, float(params.usv_safety_radius)),
        10,
        360,
    )[:, 0]
    d_bd = sd - r
    with jax.enable_x64(True):
        seen = ref_obstacles(centre, heading, length, beam, draft)
        obs = _observation(usv[0], hrov[0], seen)
        lower, upper = screen.domain_bounds(
            params, obs, seen, point[None], hrov[None, :, :2], tether[None]
        )
    # one obstacle slot per sample: the (N, C, J) = (1, 1, m) bounds
    lower, upper = np.asarray(lower)[0, 0], np.asarray(upper)[0, 0]
    assert np.all(lower <= d_bd + 1e-7) and np.all(d_bd <= upper + 1e-7)
    assert np.median(upper - lower) < 5.0


def ref_obstacles(centre, heading, length, beam, draft):
    """(J = m, N = 1) predicted obstacles, one per sample, for ``domain_bounds``."""
    m = centre.shape[0]
    f = lambda x: jnp.asarray(x)[:, None]  # noqa: E731
    position = np.concatenate([centre, np.zeros((m, 1))], -1)
    return Obstacles(
        position=jnp.asarray(position)[:, None],
        velocity=jnp.zeros((m, 1, 2)),
        heading=f(heading),
        length=f(length),
        beam=f(beam),
        draft=f(draft),
        active=jnp.ones((m, 1), bool),
    )


def _observation(usv, hrov, seen):
    """An observation with these foci heights (the bounds read only z)."""
    state = random_states(np.random.default_rng(0), 1)
    obs, _ = make_state(state)
    obs = jax.tree.map(lambda x: x[0], obs)
    return dataclasses.replace(
        obs, usv_position=jnp.asarray(usv), hrov_position=jnp.asarray(hrov)
    )


def _full_minima(config, params, obs, t, usv, hrov, radius_length):
    """(C, N) d_bd,min from every (candidate, sample, obstacle): the unscreened
    search's loop (``metrics.step_metrics`` with ``envelope.tether_radius``)."""

    def at(tj, p, hp, lp):
        seen = obstacles_at(obs.obstacles, tj)
        p3 = jnp.concatenate([p, obs.usv_position[2:]])
        h3 = jnp.concatenate([hp, obs.hrov_position[2:]])
        o = dataclasses.replace(obs, usv_position=p3, hrov_position=h3, obstacles=seen)
        r = tether_radius(config, params, o, lp)
        zero = jnp.zeros((), p.dtype)
        return step_metrics(p, seen, r, params.hull_radius, zero, zero, zero).d_bd

    d_bd = jax.vmap(jax.vmap(at), (None, 0, 0, 0))(t, usv, hrov, radius_length)
    return jnp.min(d_bd, axis=1)


def _pool(rng, dtype, c=24, j=61):
    """One scenario's observation and C random paths passing near its obstacles."""
    state = random_states(rng, 1)
    state["obs_active"][0, -1] = False  # an inactive slot
    obs, _ = make_state(state, dtype)
    obs = jax.tree.map(lambda x: x[0], obs)
    t = np.linspace(0.0, 90.0, j)
    start = np.asarray(obs.usv_position[:2])
    heading = rng.uniform(-np.pi, np.pi, (c, 1))
    speed = rng.uniform(0.0, 1.3, (c, 1))
    usv = start + t[None, :, None] * speed[..., None] * np.stack(
        [np.cos(heading), np.sin(heading)], -1
    )
    usv += np.cumsum(rng.normal(0, 0.5, (c, j, 2)), axis=1)
    hrov = usv + rng.uniform(-30, 30, (c, 1, 2))
    depth = float(obs.usv_position[2] - obs.hrov_position[2])
    d3 = np.sqrt(np.sum((usv - hrov) ** 2, -1) + depth**2)
    length = d3 + rng.uniform(-0.5, 5.0, (c, 1))
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return obs, f(t), f(usv), f(hrov), f(length)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_screened_minima_equal_the_full_computation(dtype):
    rng = np.random.default_rng(33)
    with jax.enable_x64(dtype == jnp.float64):
        params = Params.create(dtype)
        cap = float(params.rh_margin_cap)
        eps = float(jnp.finfo(dtype).eps)
        screened = jax.jit(screen.domain_minima, static_argnums=(0, 7))
        full_fn = jax.jit(_full_minima, static_argnums=0)
        hits = skipped = 0
        for _ in range(4):
            args = _pool(rng, dtype)
            full = np.asarray(full_fn(CONFIG, params, *args))
            per = np.asarray(screened(CONFIG, params, *args, True))
            row = np.asarray(screened(CONFIG, params, *args, False))
            low = full <= cap
            # Bit for bit under the CLI's XLA flags (the sweeps and the benchmark
            # rollout compare equal); the suite's fast-compile flags may round the
            # last bits of the two programs differently.
            close = dict(rtol=16 * eps, atol=16 * eps * 100.0)
            np.testing.assert_allclose(per[low], full[low], **close)
            assert np.all(per[~low] > cap - 16 * eps * 100.0)
            best = full.min(-1)
            np.testing.assert_allclose(
                np.minimum(row.min(-1), cap), np.minimum(best, cap), **close
            )
            hits += int(low.sum())
            skipped += int(np.sum((row != full) & np.isfinite(full)))
    assert hits > 0 and skipped > 0  # the cases exercise both sides of the screen


def test_prefix_count_is_the_cumsum():
    """``screen._prefix_count`` (row products and a short cumsum) is the running count
    of a (R, J) mask in row-major order, sparse or dense."""
    rng = np.random.default_rng(34)
    for share in (0.0, 0.015, 0.5, 1.0):
        rows = rng.random((300, 61)) < share
        got = np.asarray(jax.jit(screen._prefix_count)(jnp.asarray(rows)))
        np.testing.assert_array_equal(got.reshape(-1), np.cumsum(rows.reshape(-1)))
