"""ttavo_jax.planners.tta_vo.vo vs a brute-force τ × boundary clearance (docs/method.md §2, vo).

docs/method.md §2 contract: a candidate whose exact clearance
min_τ dist(r(τ), D_obs) − r_disc is ≥ 0.05 m must be safe, one whose clearance is
≤ −1e-4 m forbidden; in between either is fine.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
from hypothesis import assume, given
from hypothesis import strategies as st

from ttavo_jax.core import geometry
from ttavo_jax.core.types import Config, Params
from ttavo_jax.planners.tta_vo import vo

SAFE_ABOVE = 0.05  # m, docs/method.md §2
FORBIDDEN_BELOW = -1e-4  # m, docs/method.md §2
CONFIG = Config()


def _kernel_segments(config, r0, w, horizon, a, b, radius):
    """segment_clearance + forbidden for a batch of single-candidate cases."""

    def one(r0, w, horizon, a, b, radius):
        sd0 = geometry.ellipse_signed_distance(r0, a, b)  # as obstacle_frames does
        clr = vo.segment_clearance(
            r0,
            w,
            horizon,
            a,
            b,
            radius,
            sd0,
            config.vo_newton_iterations,
            config.vo_bisections,
        )
        forb = vo.forbidden(config, clr[None], jnp.ones(1, bool))
        return clr, forb

    clr, forb = jax.jit(jax.vmap(one))(r0, w, horizon, a, b, radius)
    return np.asarray(clr), np.asarray(forb)


def _normal_frame(a, b, t):
    """Boundary point, outward unit normal and unit tangent at parameter t."""
    foot = np.stack([a * np.cos(t), b * np.sin(t)], -1)
    normal = np.stack([np.cos(t) / a, np.sin(t) / b], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    tangent = np.stack([-normal[:, 1], normal[:, 0]], -1)
    return foot, normal, tangent


def make_segment_cases(rng, n_per=3000):
    """≥ 10,000 VO cases in 7 families, with the exact clearance where it is known.

    Ellipses: major semi-axis 0.1-100 m, aspect 1e-4..1, either orientation.
    r_disc log-uniform in [1e-3, 1e3] m, T_h in [1, 20] s, speeds 1e-2..30 m/s.
    Families (``known`` = exact clearance by construction, NaN if not known):

    0 tangent: the relative line is tangent to D̄ ⊕ δ at an interior τ0 — clearance δ;
    1 beyond: the same line but τ0 > T_h (the end-point governs);
    2 approach: the segment ends at distance r + δ moving inwards — clearance δ
      (end-points concentrated near the tips of elongated ellipses);
    3 depart: starts at distance r + δ moving outwards — clearance δ;
    4 overlap: r0 already inside D̄ (inside D_obs or in the ring);
    5 still: zero relative velocity, r0 at distance s ≥ 0 — clearance s − r;
    6 random: r0 in a box around D̄, random w.
    δ is drawn in [−0.2, 0.3] m or log-uniform close to the band edges.
    """
    fams = 7
    n = n_per * fams
    family = np.repeat(np.arange(fams), n_per)
    major = 10 ** rng.uniform(-1, 2, n)
    minor = major * 10 ** rng.uniform(-4, 0, n)
    swap = rng.random(n) < 0.3
    a, b = np.where(swap, minor, major), np.where(swap, major, minor)
    radius = 10 ** rng.uniform(-3, 3, n)
    horizon = rng.uniform(1, 20, n)
    speed = 10 ** rng.uniform(-2, 1.5, n)
    sign = rng.choice([-1.0, 1.0], n)
    delta = np.where(
        rng.random(n) < 0.5,
        rng.uniform(-0.2, 0.3, n),
        np.choose(
            rng.integers(0, 3, n),
            [
                -(10 ** rng.uniform(-5, -2, n)),  # just inside −1e-4 … 0
                10 ** rng.uniform(-4, np.log10(0.05), n),  # 1e-4 … 0.05
                0.05 + 10 ** rng.uniform(-5, -1, n),  # just above 0.05
            ],
        ),
    )
    # Boundary parameter: uniform, or near the tips/flanks of the major axis.
    t = np.where(
        rng.random(n) < 0.5,
        rng.uniform(0, 2 * np.pi, n),
        np.where(swap, np.pi / 2, 0.0)
        + rng.choice([0.0, np.pi], n)
        + sign * 10 ** rng.uniform(-6, 0, n),
    )
    foot, normal, tangent = _normal_frame(a, b, t)
    offset = radius + delta
    target = foot + offset[:, None] * normal
    known = np.where(offset > 0, delta, np.nan)

    w = speed[:, None] * sign[:, None] * tangent
    tau0 = np.where(family == 1, rng.uniform(1.0, 1.5, n), rng.uniform(0.05, 0.95, n))
    r0 = target - (tau0 * horizon)[:, None] * w
    known = np.where(family == 1, np.nan, known)

    # 2 approach / 3 depart: random direction with w·n < 0 (resp. > 0) at the target.
    ang = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, n)
    out_dir = np.cos(ang)[:, None] * normal + np.sin(ang)[:, None] * tangent
    w_in = -speed[:, None] * out_dir
    w_out = speed[:, None] * out_dir
    fam2, fam3 = family == 2, family == 3
    w = np.where(fam2[:, None], w_in, np.where(fam3[:, None], w_out, w))
    r0 = np.where(fam2[:, None], target - horizon[:, None] * w_in, r0)
    r0 = np.where(fam3[:, None], target, r0)

    # 4 overlap: inside D_obs (up to 0.9·minor deep) or in the ring of width r.
    depth = np.where(
        rng.random(n) < 0.5,
        -rng.uniform(0, 0.9, n) * np.minimum(a, b),
        rng.uniform(0, 1, n) * radius,
    )
    fam4 = family == 4
    r0 = np.where(fam4[:, None], foot + depth[:, None] * normal, r0)
    rand_dir = rng.normal(size=(n, 2))
    rand_dir /= np.linalg.norm(rand_dir, axis=1, keepdims=True)
    w = np.where(fam4[:, None], speed[:, None] * rand_dir, w)
    known = np.where(fam4, np.nan, known)

    # 5 still.
    fam5 = family == 5
    s_off = np.maximum(offset, 0.0)
    r0 = np.where(fam5[:, None], foot + s_off[:, None] * normal, r0)
    w = np.where(fam5[:, None], 0.0, w)
    known = np.where(fam5, s_off - radius, known)

    # 6 random.
    fam6 = family == 6
    extent = 3 * np.maximum(a, b) + 2 * radius
    box = rng.uniform(-1, 1, (n, 2)) * extent[:, None]
    r0 = np.where(fam6[:, None], box, r0)
    w = np.where(
        fam6[:, None],
        (extent / horizon)[:, None] * rng.uniform(0, 2, (n, 1)) * rand_dir,
        w,
    )
    known = np.where(fam6, np.nan, known)
    return dict(
        r0=r0, w=w, horizon=horizon, a=a, b=b, radius=radius, family=family, known=known
    )


@pytest.fixture(scope="module")
def segment_cases():
    rng = np.random.default_rng(7)
    cases = make_segment_cases(rng)
    clr, dmin = ref.segment_clearance(
        cases["r0"],
        cases["w"],
        cases["horizon"],
        cases["a"],
        cases["b"],
        cases["radius"],
    )
    cases.update(ref_clearance=clr, ref_dmin=dmin)
    return cases


def test_reference_reproduces_constructed_clearances(segment_cases):
    """The brute force itself is right where the clearance is known by construction."""
    c = segment_cases
    k = np.isfinite(c["known"])
    assert k.sum() > 10_000
    scale = np.maximum(np.maximum(c["a"], c["b"]), c["radius"])[k]
    ref.assert_close(c["ref_clearance"][k], c["known"][k], 0, 1e-9 * scale, "reference")


def _classify(config, c):
    clr, forb = _kernel_segments(
        config, c["r0"], c["w"], c["horizon"], c["a"], c["b"], c["radius"]
    )
    forb = forb.astype(bool)
    truth = c["ref_clearance"]
    must_be_safe = truth >= SAFE_ABOVE
    must_be_forbidden = truth <= FORBIDDEN_BELOW
    wrongly_forbidden = must_be_safe & forb
    wrongly_safe = must_be_forbidden & ~forb
    return clr, forb, must_be_safe, must_be_forbidden, wrongly_forbidden, wrongly_safe


def _describe(c, clr, idx, limit=3):
    rows = []
    for i in idx[:limit]:
        rows.append(
            f"family {c['family'][i]}: r0={c['r0'][i].tolist()}, "
            f"w={c['w'][i].tolist()}, "
            f"T_h={c['horizon'][i]!r}, a={c['a'][i]!r}, b={c['b'][i]!r}, "
            f"r={c['radius'][i]!r}: kernel {clr[i]!r}, exact {c['ref_clearance'][i]!r}"
        )
    return "\n".join(rows)


def test_vo_membership_vs_brute_force(segment_cases):
    """Zero misclassifications outside the docs/method.md §2 band on 21,000 cases."""
    c = segment_cases
    clr, forb, safe, forbid, wrong_f, wrong_s = _classify(CONFIG, c)
    n = len(clr)
    assert n >= 10_000
    assert safe.sum() > 2000 and forbid.sum() > 2000  # both sides well represented
    counts = np.bincount(c["family"][wrong_s], minlength=7)
    msg = (
        f"{n} cases, {safe.sum()} must be safe, {forbid.sum()} must be forbidden, "
        f"{n - safe.sum() - forbid.sum()} in the band; wrongly forbidden "
        f"{wrong_f.sum()}, wrongly safe {wrong_s.sum()} (per family {counts})\n"
    )
    print(msg)
    assert wrong_s.sum() == 0, msg + _describe(c, clr, np.flatnonzero(wrong_s))
    assert wrong_f.sum() == 0, msg + _describe(c, clr, np.flatnonzero(wrong_f))


def test_vo_membership_converged_end_point(segment_cases):
    """With a converged end-point distance (30 Newton steps) the contract holds."""
    c = segment_cases
    config = CONFIG.replace(vo_newton_iterations=30)
    clr, forb, safe, forbid, wrong_f, wrong_s = _classify(config, c)
    msg = f"wrongly forbidden {wrong_f.sum()}, wrongly safe {wrong_s.sum()}\n"
    assert wrong_s.sum() == 0, msg + _describe(c, clr, np.flatnonzero(wrong_s))
    assert wrong_f.sum() == 0, msg + _describe(c, clr, np.flatnonzero(wrong_f))


def _value_errors(config, c):
    clr, *_ = _classify(config, c)
    scale = np.maximum(np.maximum(c["a"], c["b"]), c["radius"])
    outside = c["ref_dmin"] > 1e-6 * scale  # the segment never enters D_obs
    err = np.abs(clr - c["ref_clearance"])
    return clr, outside, err, scale


def test_clearance_value_default_accuracy(segment_cases):
    """Default end-point accuracy: what Config/segment_clearance document, < 1e-3 m."""
    c = segment_cases
    clr, outside, err, scale = _value_errors(CONFIG, c)
    assert outside.sum() > 10_000
    assert err[outside].max() < 1e-3, err[outside].max()


def test_clearance_value_exact_outside(segment_cases):
    """With ellipse_foot's own defaults (6 bisections + 8 Newton) the value is exact."""
    c = segment_cases
    config = CONFIG.replace(vo_newton_iterations=8, vo_bisections=6)
    clr, outside, err, scale = _value_errors(config, c)
    tol = 1e-6 * np.maximum(1.0, scale)
    bad = outside & (err > tol)
    assert outside.sum() > 10_000
    assert not bad.any(), (
        f"{bad.sum()} of {outside.sum()} outside segments off by more than 1e-6·scale; "
        f"max error {err[outside].max():.3e} m\n"
        + _describe(c, clr, np.flatnonzero(bad)[np.argsort(-err[bad])])
    )


def test_clearance_value_exact_outside_converged(segment_cases):
    c = segment_cases
    clr, outside, err, scale = _value_errors(CONFIG.replace(vo_newton_iterations=30), c)
    ref.assert_close(
        clr[outside],
        c["ref_clearance"][outside],
        0,
        1e-6 * np.maximum(1, scale[outside]),
        "clearance (30 Newton steps)",
    )


def test_clearance_inside_is_a_negative_bound(segment_cases):
    """Segments entering D_obs: the kernel's value is ≤ −r_disc (docstring)."""
    c = segment_cases
    clr, *_ = _classify(CONFIG, c)
    entered = c["ref_dmin"] == 0
    assert entered.sum() > 1000
    assert np.all(clr[entered] <= -c["radius"][entered] + 1e-9 * c["radius"][entered])


def test_vo_grazing_paths_are_forbidden():
    """Paths that touch D_obs (distance 0) have clearance −r_disc: forbidden."""
    rows = []
    for a, b in [(1.0, 1.0), (5.0, 2.0), (3.0, 7.0), (50.0, 0.5), (0.2, 20.0)]:
        for r in (1e-3, 0.05, 2.0, 300.0):
            for s in (1.0, -1.0):
                # Along x at y = ±b touching (0, ±b); along y at x = ±a, (±a, 0).
                rows.append(((-4 * a, s * b), (1.0, 0.0), 8 * a, a, b, r))
                rows.append(((s * a, 3 * b), (0.0, -0.5), 12 * b, a, b, r))
    r0, w, horizon, a, b, r = (np.array(x, float) for x in zip(*rows, strict=True))
    truth, dmin = ref.segment_clearance(r0, w, horizon, a, b, r)
    ref.assert_close(dmin, 0.0, 0, 1e-9 * np.maximum(a, b), "reference: paths touch")
    clr, forb = _kernel_segments(CONFIG, r0, w, horizon, a, b, r)
    wrong = ~forb.astype(bool)
    assert not wrong.any(), (
        f"{wrong.sum()} of {len(rows)} grazing paths marked safe\n"
        + "\n".join(
            f"r0={r0[i].tolist()}, w={w[i].tolist()}, T_h={horizon[i]}, a={a[i]}, "
            f"b={b[i]}, r={r[i]}: kernel {clr[i]!r}, exact {truth[i]!r}"
            for i in np.flatnonzero(wrong)[:4]
        )
    )


def test_segment_clearance_honours_bisections(segment_cases):
    """iterations=0, bisections=60: log-space bisection alone is converged."""
    c = segment_cases
    scale = np.maximum(np.maximum(c["a"], c["b"]), c["radius"])
    # The horizon end-point governs and the segment stays outside D_obs.
    end = (c["family"] == 2) & (c["ref_dmin"] > 1e-6 * scale)
    assert end.sum() > 1000
    fn = jax.jit(
        jax.vmap(
            lambda r0, w, t, a, b, r: vo.segment_clearance(
                r0, w, t, a, b, r, geometry.ellipse_signed_distance(r0, a, b), 0, 60
            )
        )
    )
    args = [c[k][end] for k in ("r0", "w", "horizon", "a", "b", "radius")]
    got = np.asarray(fn(*args))
    ref.assert_close(
        got, c["ref_clearance"][end], 0, 1e-6 * scale[end], "bisection only"
    )


finite = dict(allow_nan=False, allow_infinity=False)


_segment_jit = jax.jit(vo.segment_clearance, static_argnames=("iterations",))


@given(
    radius_obs=st.floats(0.1, 50, **finite),
    r_disc=st.floats(1e-3, 1e3, **finite),
    x0=st.floats(-200, 200, **finite),
    y0=st.floats(-200, 200, **finite),
    wx=st.sampled_from([0.0, 1.0, -1.0, 0.5, 3.0]),
    wy=st.sampled_from([0.0, 1.0, -2.0, 1e-9]),
    horizon=st.floats(0.5, 30, **finite),
)
def test_circle_clearance_closed_form(radius_obs, r_disc, x0, y0, wx, wy, horizon):
    """a = b: clearance = min_τ |r0 + τw| − R − r (closed form), edge velocities."""
    r0 = np.array([x0, y0])
    w = np.array([wx, wy])
    ww = w @ w
    tau = 0.0 if ww == 0 else np.clip(-(r0 @ w) / ww, 0.0, horizon)
    closest = np.linalg.norm(r0 + tau * w)
    want = max(closest - radius_obs, 0.0) - r_disc
    sd0 = np.linalg.norm(r0) - radius_obs
    got = float(_segment_jit(r0, w, horizon, radius_obs, radius_obs, r_disc, sd0, 30))
    # Exactly touching paths are test_vo_grazing_paths_are_forbidden (kernel bug).
    assume(abs(closest - radius_obs) > 1e-9 * radius_obs)
    if closest > radius_obs * (1 + 1e-9):
        assert abs(got - want) <= 1e-9 * (1 + abs(r0).max() + radius_obs + r_disc)
    else:
        assert got <= -r_disc + 1e-12 * r_disc
    forb = bool(vo.forbidden(CONFIG, jnp.array([got]), jnp.array([True])))
    if want >= SAFE_ABOVE:
        assert not forb
    if want <= FORBIDDEN_BELOW:
        assert forb


# ------------------------------------------------------------ obstacle level (N slots)
def _obstacle_states(rng, s, n_obs=4):
    usv = rng.uniform(-50, 50, (s, 2))
    bearing = rng.uniform(-np.pi, np.pi, (s, n_obs))
    dist = rng.uniform(0, 45, (s, n_obs))
    pos = usv[:, None] + dist[..., None] * np.stack(
        [np.cos(bearing), np.sin(bearing)], -1
    )
    # Exactly at d_risk = 30 m: offsets (±18, ±24), (30, 0), (0, −30) are exact.
    exact = np.array([[18.0, 24.0], [-18.0, 24.0], [30.0, 0.0], [0.0, -30.0]])
    on_edge = rng.random((s, n_obs)) < 0.1
    pick = exact[rng.integers(0, 4, (s, n_obs))]
    pos = np.where(on_edge[..., None], usv[:, None] + pick, pos)
    length = np.where(
        rng.random((s, n_obs)) < 0.2, 100.0, rng.uniform(2, 20, (s, n_obs))
    )
    beam = length * 10 ** rng.uniform(-2, -0.2, (s, n_obs))
    heading = rng.uniform(-np.pi, np.pi, (s, n_obs))
    speed = rng.uniform(0, 3, (s, n_obs))
    vel = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    vel = np.where(rng.random((s, n_obs, 1)) < 0.2, rng.normal(size=(s, n_obs, 2)), vel)
    active = rng.random((s, n_obs)) < 0.8
    r_disc = 10 ** rng.uniform(-3, np.log10(30), (s, n_obs))
    pos3 = np.concatenate([pos, np.zeros((s, n_obs, 1))], -1)
    return dict(
        usv=usv,
        pos=pos3,
        vel=vel,
        heading=heading,
        length=length,
        beam=beam,
        active=active,
        r_disc=r_disc,
        on_edge=on_edge,
    )


def _obstacles(st_, scenario, dtype=jnp.float64):
    return scenario.make_obstacles(
        st_["pos"],
        st_["vel"],
        st_["heading"],
        st_["length"],
        st_["beam"],
        np.ones_like(st_["length"]),
        st_["active"],
        dtype,
    )


@functools.lru_cache
def _obstacle_level_fn(config):
    def one(params, obstacles, usv, r_disc, velocities):
        r0, a, b, sd0 = vo.obstacle_frames(obstacles, usv)
        in_risk = vo.risk_set(config, params, obstacles, usv, sd0, r_disc)
        clr = vo.velocity_clearance(
            config, params, obstacles, r0, a, b, sd0, r_disc, velocities
        )
        return r0, a, b, sd0, in_risk, clr, vo.forbidden(config, clr, in_risk)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0)))


def _obstacle_level(config, params, obstacles, usv, r_disc, velocities):
    out = _obstacle_level_fn(config)(params, obstacles, usv, r_disc, velocities)
    return [np.asarray(x) for x in out]


def test_obstacle_level_vs_brute_force(rng, scenario):
    s, m, n_obs = 60, 96, 4
    st_ = _obstacle_states(rng, s, n_obs)
    ang = rng.uniform(-np.pi, np.pi, (s, m))
    spd = rng.uniform(0, 3, (s, m))
    spd[:, 0] = 0.0
    vel = spd[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    params = Params.create()
    r0, a, b, sd0, in_risk, clr, forb = _obstacle_level(
        CONFIG, params, _obstacles(st_, scenario), st_["usv"], st_["r_disc"], vel
    )
    # Frames and the centre-distance risk set (strict <; inactive slots excluded).
    rel = st_["usv"][:, None] - st_["pos"][..., :2]
    ref.assert_close(r0, ref.to_body(rel, st_["heading"]), 0, 1e-12, "r0")
    ra, rb = ref.obstacle_semi_axes(st_["length"], st_["beam"])
    ref.assert_close(a, ra, 1e-15, 0, "a")
    want_sd0 = ref.ellipse_signed_distance_dense(
        r0.reshape(-1, 2), ra.ravel(), rb.ravel()
    )
    ref.assert_close(sd0.ravel(), want_sd0, 1e-6, 1e-10 * ra.max(), "sd0")
    centre_dist = np.linalg.norm(rel, axis=-1)
    want_risk = (centre_dist < 30.0) & st_["active"]
    np.testing.assert_array_equal(in_risk, want_risk)
    assert np.all(~in_risk[st_["on_edge"]])  # exactly at d_risk: not in the risk set
    assert st_["on_edge"].sum() > 10 and want_risk.sum() > 50
    # Brute-force clearance of every (state, candidate, obstacle) in the inertial frame.
    shape = (s, m, n_obs)
    bc = lambda x: np.broadcast_to(x, shape).ravel()  # noqa: E731
    rel_b = np.broadcast_to(rel[:, None], shape + (2,)).reshape(-1, 2)
    w_b = (vel[:, :, None, :] - st_["vel"][:, None]).reshape(-1, 2)
    truth, _ = ref.segment_clearance(
        rel_b,
        w_b,
        8.5,
        bc(ra[:, None]),
        bc(rb[:, None]),
        bc(st_["r_disc"][:, None]),
        heading=bc(st_["heading"][:, None]),
    )
    truth = truth.reshape(shape)
    # Per-obstacle value where the segment stays clear of D_obs by a margin.
    clear = truth + st_["r_disc"][:, None] > 1e-3
    far = clear & (truth < 50)
    ref.assert_close(clr[far], truth[far], 0, 1e-4, "velocity_clearance")
    # V_forb over the risk set: the docs/method.md §2 band rule.
    risk_b = np.broadcast_to(want_risk[:, None], shape)
    worst = np.where(risk_b, truth, np.inf).min(axis=-1)
    must_safe, must_forbid = worst >= SAFE_ABOVE, worst <= FORBIDDEN_BELOW
    wrong_f, wrong_s = (must_safe & forb).sum(), (must_forbid & ~forb).sum()
    print(
        f"obstacle level: {s * m} candidates, {must_safe.sum()} safe, "
        f"{must_forbid.sum()} forbidden, wrongly forbidden {wrong_f}, wrongly safe "
        f"{wrong_s}"
    )
    assert must_safe.sum() > 500 and must_forbid.sum() > 500
    assert wrong_f == 0 and wrong_s == 0


def test_inactive_and_out_of_risk_obstacles_never_forbid(scenario):
    """The USV sits inside each obstacle's domain, but none of them counts."""
    params = Params.create()
    usv = np.zeros((1, 2))
    pos = np.array([[[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [18.0, -24.0, 0.0]]])
    st_ = dict(
        pos=pos,
        vel=np.zeros((1, 3, 2)),
        heading=np.zeros((1, 3)),
        length=np.array([[10.0, 100.0, 100.0]]),
        beam=np.array([[5.0, 80.0, 80.0]]),
        active=np.array([[False, True, True]]),
    )
    r_disc = np.array([[50.0, 50.0, 50.0]])
    vel = np.random.default_rng(0).normal(size=(1, 64, 2))
    *_, sd0, in_risk, clr, forb = _obstacle_level(
        CONFIG, params, _obstacles(st_, scenario), usv, r_disc, vel
    )
    assert np.all(clr <= 0)  # each obstacle alone would forbid every candidate
    assert not in_risk.any() and not forb.any()
    # With the same obstacles active and in range everything is forbidden.
    st_["active"][:] = True
    st_["pos"] = pos * 0.5
    *_, in_risk, clr, forb = _obstacle_level(
        CONFIG, params, _obstacles(st_, scenario), usv, r_disc, vel
    )
    assert in_risk.all() and forb.all()


def test_usv_inside_expanded_domain_forbids_everything(rng, scenario):
    """r0 ∈ D̄ (inside D_obs or within r_disc of it): every v is forbidden."""
    params = Params.create(risk_distance=1e4)  # long vessels: centres beyond 30 m
    s = 50
    st_ = _obstacle_states(rng, s, 1)
    st_["active"][:] = True
    a, b = ref.obstacle_semi_axes(st_["length"], st_["beam"])
    t = rng.uniform(0, 2 * np.pi, s)
    foot, normal, _ = _normal_frame(a[:, 0], b[:, 0], t)
    depth = rng.uniform(-0.5, 0.9, s) * np.minimum(st_["r_disc"][:, 0], b[:, 0])
    body = foot + depth[:, None] * normal
    c, sn = np.cos(st_["heading"][:, 0]), np.sin(st_["heading"][:, 0])
    inertial = np.stack(
        [c * body[:, 0] - sn * body[:, 1], sn * body[:, 0] + c * body[:, 1]], -1
    )
    st_["pos"][:, 0, :2] = st_["usv"] - inertial
    # Truly inside D̄: exact clearance ≤ −1e-4 m (reference distance).
    sd = ref.ellipse_signed_distance_dense(body, a[:, 0], b[:, 0])
    assert np.all(sd - st_["r_disc"][:, 0] <= -1e-4)
    vel = rng.normal(size=(s, 64, 2)) * 3
    *_, in_risk, clr, forb = _obstacle_level(
        CONFIG, params, _obstacles(st_, scenario), st_["usv"], st_["r_disc"], vel
    )
    assert in_risk.all()
    assert forb.all()


def test_domain_risk_screening(rng, scenario):
    """risk_screening="domain": sd(p_USV, D_obs) − r_disc < d_risk (strict)."""
    config = CONFIG.replace(risk_screening="domain")
    params = Params.create()
    s = 200
    st_ = _obstacle_states(rng, s, 4)
    vel = np.zeros((s, 1, 2))
    r0, a, b, sd0, in_risk, _, _ = _obstacle_level(
        config, params, _obstacles(st_, scenario), st_["usv"], st_["r_disc"], vel
    )
    ra, rb = ref.obstacle_semi_axes(st_["length"], st_["beam"])
    rel = st_["usv"][:, None] - st_["pos"][..., :2]
    want_sd0 = ref.ellipse_signed_distance_dense(
        ref.to_body(rel, st_["heading"]).reshape(-1, 2), ra.ravel(), rb.ravel()
    ).reshape(s, 4)
    margin = want_sd0 - st_["r_disc"] - 30.0
    clear = np.abs(margin) > 1e-9
    want = (margin < 0) & st_["active"]
    np.testing.assert_array_equal(in_risk[clear], want[clear])
    # A long vessel whose centre is beyond d_risk but whose hull is close is screened.
    assert np.any(want & (np.linalg.norm(rel, axis=-1) >= 30))


# ------------------------------------------------------------------- candidate grid
@pytest.mark.parametrize(
    "side, n_psi, n_u", [("starboard", 150, 13), ("both", 7, 4), ("starboard", 3, 1)]
)
def test_candidate_grid(side, n_psi, n_u):
    config = Config(heading_side=side, heading_samples=n_psi, speed_samples=n_u)
    params = Params.create(heading_resolution_deg=0.7, speed_min=0.2, speed_max=1.5)
    heading_nom = 0.4
    headings, speeds, vel = (
        np.asarray(x) for x in vo.candidate_grid(config, params, heading_nom)
    )
    want_h, want_u, want_v = ref.candidate_grid(
        heading_nom, n_psi, 0.7, 0.2, 1.5, n_u, side
    )
    assert headings.shape == (config.n_headings,)
    ref.assert_close(headings, want_h, 0, 1e-14, "headings")
    ref.assert_close(speeds, want_u, 0, 1e-14, "speeds")
    ref.assert_close(vel, want_v, 0, 1e-14, "velocities")
    assert headings[0] == heading_nom if side == "starboard" else True
    assert np.all(np.diff(headings) < 0)  # starboard = decreasing ψ (docs/method.md §1)
