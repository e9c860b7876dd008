"""ttavo_jax.core.tether vs eq. tether_update / tether_velocity.

Paper §III-A, docs/method.md §3.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from hypothesis import given
from hypothesis import strategies as st

from ttavo_jax.core import tether
from ttavo_jax.core.types import PARAM_KEYS, Params

P0 = Params.create()


def _random_tether_cases(rng, n):
    """L_prev around L0 and L_max, d_UH around η·L_prev (and exactly on it)."""
    l0 = rng.uniform(10, 40, n)
    l_max = l0 + rng.uniform(0, 80, n)
    eta = rng.uniform(0.5, 0.99, n)
    rate_rel = rng.uniform(0.05, 2, n)
    rate_rec = rng.uniform(0.05, 2, n)
    dt = rng.choice([0.05, 0.1, 0.5, 1.0], n)
    kind = rng.integers(0, 6, n)
    l_prev = np.choose(
        kind,
        [
            rng.uniform(l0, l_max),
            l0,  # exactly L0: no recovery
            l_max,  # exactly L_max: release capped
            l_max - rng.uniform(0, 1, n) * rate_rel * dt,  # within one step of the cap
            l0 + rng.uniform(0, 1, n) * rate_rec * dt,  # within one step of the floor
            rng.uniform(0.5, 1.0, n) * l0,  # below L0 (no recovery)
        ],
    )
    d_kind = rng.integers(0, 3, n)
    d_uh = np.choose(
        d_kind,
        [
            rng.uniform(0.3, 1.2, n) * l_prev,
            eta * l_prev,  # exactly on the threshold: R_rel fires (≥)
            np.nextafter(eta * l_prev, 0),  # just below: it does not
        ],
    )
    nominal_safe = rng.random(n) < 0.5
    return dict(
        l_prev=l_prev,
        l0=l0,
        l_max=l_max,
        eta=eta,
        rate_rel=rate_rel,
        rate_rec=rate_rec,
        dt=dt,
        d_uh=d_uh,
        nominal_safe=nominal_safe,
    )


def batched_params(n, **values):
    """Params whose every leaf has a leading axis n (for jax.vmap)."""
    return Params.create(
        **{
            k: np.broadcast_to(values.get(k, getattr(Params, k)), (n,))
            for k in PARAM_KEYS
        }
    )


def _params(c):
    return batched_params(
        len(c["l_prev"]),
        tether_length_nominal=c["l0"],
        tether_length_max=c["l_max"],
        release_threshold=c["eta"],
        release_rate=c["rate_rel"],
        recovery_rate=c["rate_rec"],
    )


def _kernel_update(c, enabled=True, guard=False):
    fn = jax.vmap(
        lambda lp, p, dt, ns, d: tether.update_length(lp, p, dt, ns, d, enabled, guard)
    )
    out = jax.jit(fn)(c["l_prev"], _params(c), c["dt"], c["nominal_safe"], c["d_uh"])
    return [np.asarray(x) for x in out]


def test_update_length_vs_equation(rng):
    c = _random_tether_cases(rng, 20000)
    new, release, recover = _kernel_update(c)
    want, r_rel, r_rec = ref.tether_update(
        c["l_prev"],
        c["nominal_safe"],
        c["d_uh"],
        c["l0"],
        c["l_max"],
        c["eta"],
        c["rate_rel"],
        c["rate_rec"],
        c["dt"],
    )
    np.testing.assert_array_equal(release, r_rel)
    np.testing.assert_array_equal(recover, r_rec)
    ref.assert_close(new, want, 1e-15, 0, "L_tet^t")
    # Every branch, and both sides of the threshold, are exercised.
    assert r_rel.sum() > 1000 and r_rec.sum() > 1000 and (~r_rel & ~r_rec).sum() > 1000
    on = c["d_uh"] == c["eta"] * c["l_prev"]
    assert release[on & ~c["nominal_safe"]].all()
    below = c["d_uh"] < c["eta"] * c["l_prev"]
    assert not release[below].any()
    # Release iff v_nom forbidden and d_UH ≥ η·L_prev; never beyond L_max.
    assert np.all(new[release] <= c["l_max"][release])
    assert np.all(new[release] >= np.minimum(c["l_prev"], c["l_max"])[release])
    # Recovery floors at L0 and never lengthens.
    assert np.all(new[recover] >= c["l0"][recover])
    assert np.all(new[recover] <= c["l_prev"][recover])


def test_update_length_disabled(rng):
    """planar-vo / basic-vo: L stays as it is, nothing fires."""
    c = _random_tether_cases(rng, 2000)
    new, release, recover = _kernel_update(c, enabled=False)
    np.testing.assert_array_equal(new, c["l_prev"])
    assert not release.any() and not recover.any()


def test_recovery_guard(rng):
    """recovery_guard: recovery never takes L below d_UH/η_rel (nor raises L)."""
    c = _random_tether_cases(rng, 20000)
    c["nominal_safe"][:] = True
    new, release, recover = _kernel_update(c, guard=True)
    plain, _, r_rec = ref.tether_update(
        c["l_prev"],
        c["nominal_safe"],
        c["d_uh"],
        c["l0"],
        c["l_max"],
        c["eta"],
        c["rate_rel"],
        c["rate_rec"],
        c["dt"],
    )
    np.testing.assert_array_equal(recover, r_rec)
    assert not release.any()
    floor = c["d_uh"] / c["eta"]
    r = recover
    assert np.all(new[r] <= c["l_prev"][r])
    assert np.all(new[r] >= c["l0"][r])
    assert np.all(new[r] >= np.minimum(c["l_prev"], floor)[r] * (1 - 1e-15))
    # Where the plain recovery already respects the floor, the guard changes nothing.
    free = r & (plain >= floor)
    ref.assert_close(new[free], plain[free], 1e-15, 0, "guard inactive")
    # Where it does not, the guard binds at d_UH/η (or keeps L_prev).
    bound = r & (plain < floor)
    assert bound.sum() > 500
    ref.assert_close(
        new[bound], np.minimum(c["l_prev"], floor)[bound], 1e-15, 0, "guard active"
    )
    # Not recovering (L_prev ≤ L0): unchanged.
    np.testing.assert_array_equal(new[~r], c["l_prev"][~r])


finite = dict(allow_nan=False, allow_infinity=False)


@given(
    l_a=st.floats(0, 200, **finite),
    l_b=st.floats(0, 200, **finite),
    rate=st.floats(0, 5, **finite),
    dt=st.floats(0, 2, **finite),
    l_max=st.floats(1, 200, **finite),
)
def test_release_monotone(l_a, l_b, rate, dt, l_max):
    """released_length is monotone in L_prev and the rate, and capped at L_max."""
    params = Params.create(release_rate=rate, tether_length_max=l_max)
    lo, hi = sorted((l_a, l_b))
    r_lo = float(tether.released_length(lo, params, dt))
    r_hi = float(tether.released_length(hi, params, dt))
    assert r_lo <= r_hi
    assert r_hi <= l_max
    assert r_lo >= min(lo, l_max)
    faster = Params.create(release_rate=rate + 0.5, tether_length_max=l_max)
    assert float(tether.released_length(lo, faster, dt)) >= r_lo
    assert r_lo == pytest.approx(min(l_max, lo + rate * dt), rel=1e-15, abs=1e-15)


def test_separation_direction(rng):
    n = 5000
    p_u = rng.uniform(-50, 50, (n, 3))
    p_h = rng.uniform(-50, 50, (n, 3))
    p_h[: n // 10, :2] = p_u[: n // 10, :2]  # d_xy = 0: previous direction
    prev = rng.normal(size=(n, 2))
    prev /= np.linalg.norm(prev, axis=1, keepdims=True)
    e, d_xy = (np.asarray(x) for x in jax.vmap(tether.separation)(p_u, p_h, prev))
    want_e, want_d = ref.separation_direction(p_u, p_h, prev)
    ref.assert_close(e, want_e, 0, 1e-14, "e_UH")
    ref.assert_close(d_xy, want_d, 1e-15, 0, "d_UH,xy")
    np.testing.assert_array_equal(e[: n // 10], prev[: n // 10])  # exactly the fallback
    np.testing.assert_array_equal(d_xy[: n // 10], 0.0)
    # e_UH points from the HROV to the USV.
    delta = p_u[n // 10 :, :2] - p_h[n // 10 :, :2]
    assert np.all(np.sum(e[n // 10 :] * delta, axis=1) > 0)
    # Finite gradient of e_UH at d_xy = 0 (double where).
    g = jax.jacobian(lambda u: tether.separation(u, p_h[0], prev[0])[0])(p_h[0])
    assert np.all(np.isfinite(np.asarray(g)))


def test_separation_rate_limit(rng):
    """c_xy = (√max(L_ava² − h², 0) − d_xy)/Δt, with L_ava = min(L_max, L + L̇Δt)."""
    n = 5000
    l_prev = rng.uniform(5, 60, n)
    h = np.where(rng.random(n) < 0.2, rng.uniform(60, 80, n), rng.uniform(0, 40, n))
    h[:10] = l_prev[:10]  # L_ava slightly above h
    d_xy = rng.uniform(0, 50, n)
    dt = rng.choice([0.05, 0.1, 1.0], n)
    l_max = np.where(rng.random(n) < 0.3, l_prev, l_prev + 30)
    params = batched_params(n, tether_length_max=l_max, release_rate=0.35)
    l_ava = np.asarray(jax.vmap(tether.released_length)(l_prev, params, dt))
    ref.assert_close(
        l_ava, ref.available_length(l_prev, l_max, 0.35, dt), 1e-15, 0, "L_ava"
    )
    got = np.asarray(jax.vmap(tether.separation_rate_limit)(l_ava, h, d_xy, dt))
    want = ref.c_xy(l_ava, h, d_xy, dt)
    ref.assert_close(got, want, 1e-12, 1e-12, "c_xy")
    short = l_ava < h  # sqrt clamps to 0: c_xy = −d_xy/Δt
    assert short.sum() > 100
    ref.assert_close(got[short], -d_xy[short] / dt[short], 1e-15, 0, "clamped")
    # Finite gradient where the clamp is active and at L_ava = h.
    for l_ava_i, h_i in ((10.0, 20.0), (15.0, 15.0)):
        grad = jax.grad(tether.separation_rate_limit, argnums=(0, 1))(
            l_ava_i, h_i, 3.0, 0.1
        )
        assert np.all(np.isfinite(np.asarray(grad)))


def test_tether_excess_and_v_tet(rng):
    n = 4000
    v = rng.normal(size=(n, 7, 2))
    e = rng.normal(size=(n, 2))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    v_h = rng.normal(size=(n, 2))
    cxy = rng.normal(size=n)
    got = np.asarray(jax.vmap(tether.tether_excess)(v, e, v_h, cxy))
    want = np.sum((v - v_h[:, None]) * e[:, None], -1) - cxy[:, None]
    ref.assert_close(got, want, 1e-12, 1e-12, "excess")
    np.testing.assert_array_equal(
        got <= 0, ref.in_v_tet(v, e[:, None], v_h[:, None], cxy[:, None])
    )


def test_update_length_paper_example():
    """Paper defaults: L0 = 22.5, η = 0.9, L̇_rel = 0.35, L̇_rec = 0.2, Δt = 0.1."""
    p = P0
    # Forbidden nominal, d_UH = 20.25 = 0.9·22.5 → release by 0.035 m.
    new, rel, rec = tether.update_length(22.5, p, 0.1, False, 0.9 * 22.5)
    assert bool(rel) and not bool(rec)
    assert float(new) == pytest.approx(22.535, abs=1e-12)
    # Just below the threshold: keep L.
    new, rel, _ = tether.update_length(22.5, p, 0.1, False, 20.2)
    assert not bool(rel) and float(new) == 22.5
    # Safe nominal with L = 25: recover by 0.02 m; at L0: stay.
    new, rel, rec = tether.update_length(25.0, p, 0.1, True, 30.0)
    assert bool(rec) and float(new) == pytest.approx(24.98, abs=1e-12)
    new, _, rec = tether.update_length(22.5, p, 0.1, True, 30.0)
    assert not bool(rec) and float(new) == 22.5
    new, _, _ = tether.update_length(22.51, p, 0.1, True, 30.0)
    assert float(new) == 22.5  # floored at L0
    new, _, _ = tether.update_length(99.99, p, 0.1, False, 99.0)
    assert float(new) == 100.0  # capped at L_max
    assert jnp.asarray(new).dtype == jnp.float64
