"""Proof of unavoidability (ttavo_jax.avoid.proof), re-verified by brute force.

Hand-built encounters: unavoidable by the speed limit, by the release rate, by a domain
wider than the tether's reach, and one that only the propagated argument proves (a bar
wider than the tether disk sweeping across it); a trivially avoidable one and random
far-away encounters are never proven. Every proof is re-checked with float64 NumPy on a
grid three times finer than the proof's cells, with the signed distance of
tests/reference.py and the HROV and obstacle motion recomputed here (no kernel code).
"""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import (
    disc_radius_literal,
    ellipse_signed_distance_fast,
    obstacle_semi_axes,
    to_body,
)

from ttavo_jax.avoid import proof as P
from ttavo_jax.core.envelope import disc_radius
from ttavo_jax.core.loop import SPEED_TOLERANCE
from ttavo_jax.core.types import Obstacles, Params, Scenario

N_STEPS = 900  # 90 s at Δt = 0.1 s: one compiled kernel for every test
GRID = 64
MACRO = 20
SLOTS = 2
FINE = 3  # brute-force points per cell side


def encounter(
    vessels=(),
    hrov=(0.0, 0.0, -15.0),
    route=((0.0, 0.0), (1.0, 0.0)),
    hrov_speed=0.0,
    usv=(0.0, 0.0, 0.0),
    current=(0.0, 0.0),
    dt=0.1,
    surge_time_constant=2.0,
):
    """(Scenario, plain dict) of one encounter; vessels: dicts xy, heading_deg, speed,
    length, beam, draft (default 2 m) (SLOTS slots, the rest inactive far away)."""
    pos = np.tile([1e6, 1e6, 0.0], (SLOTS, 1))
    vel, heading = np.zeros((SLOTS, 2)), np.zeros(SLOTS)
    length, beam, active = np.ones(SLOTS), np.ones(SLOTS), np.zeros(SLOTS, bool)
    draft = np.full(SLOTS, 2.0)
    for i, v in enumerate(vessels):
        pos[i, :2] = v["xy"]
        heading[i] = math.radians(v.get("heading_deg", 0.0))
        vel[i] = v.get("speed", 0.0) * np.array(
            [np.cos(heading[i]), np.sin(heading[i])]
        )
        length[i], beam[i], active[i] = v["length"], v["beam"], True
        draft[i] = v.get("draft", 2.0)
    f = lambda x: jnp.asarray(np.asarray(x, float))  # noqa: E731
    obstacles = Obstacles(
        f(pos),
        f(vel),
        f(heading),
        f(length),
        f(beam),
        f(draft),
        jnp.asarray(active),
    )
    scenario = Scenario(
        dt=f(dt),
        usv_position=f(usv),
        hrov_position=f(hrov),
        route=f(route),
        route_count=jnp.asarray(len(route), jnp.int32),
        hrov_speed=f(hrov_speed),
        obstacles=obstacles,
        current=f(current),
        obstacle_noise=f([0.0, 0.0]),
        noise_key=jnp.zeros(2, jnp.uint32),
        surge_time_constant=f(surge_time_constant),
        heading_time_constant=f(1.5),
        yaw_rate_max=f(0.3),
    )
    plain = dict(
        usv=np.array(usv, float),
        hrov=np.array(hrov, float),
        route=np.array(route, float),
        hrov_speed=hrov_speed,
        dt=dt,
        current=np.array(current, float),
        obs_xy=pos[active, :2],
        obs_v=vel[active],
        obs_heading=heading[active],
        obs_length=length[active],
        obs_beam=beam[active],
        obs_draft=draft[active],
    )
    return scenario, plain


def wide(xy, heading_deg, speed, length=60.0, beam=30.0, draft=2.0):
    return dict(
        xy=xy, heading_deg=heading_deg, speed=speed, length=length, beam=beam,
        draft=draft,
    )  # fmt: skip


FLOOR_SIDE = 18.0 / math.sqrt(3.0)  # m: a circular domain of radius 9 m


CASES = {
    # 60 m × 30 m at 3 m/s overtaking from 60 m behind: the USV (1.3 m/s) cannot get
    # out of its domain + r_tether; the tether (L0 = 100 m, HROV 95 m deep, a 31 m
    # disk and r_tether ≥ 5.9 m near the HROV) is not what binds.
    "speed": (
        dict(tether_length_nominal=100.0, tether_length_max=100.0),
        dict(
            vessels=[wide((-60.0, 0.0), 0.0, 3.0)],
            route=((0.0, 0.0), (300.0, 0.0)),
            hrov_speed=1.2,
            hrov=(0.0, 0.0, -95.0),
        ),
    ),
    # the same vessel crossing over a resting HROV at t ≈ 25 s, before L0 + L̇_rel·t
    # lets the USV get 31 m away.
    "release": ({}, dict(vessels=[wide((0.0, -125.0), 90.0, 5.0)])),
    # depth 20 m, L_max 23 m: horizontal reach 11.4 m, under a 100 m × 40 m vessel.
    "reach": (
        dict(tether_length_max=23.0),
        dict(
            vessels=[wide((0.0, -110.0), 90.0, 1.0, 100.0, 40.0)],
            hrov=(0.0, 0.0, -20.0),
        ),
    ),
    # a bar (domain 27 m thick, 79 m wide) sweeps across the 22 m tether disk: never
    # covers it at one time, but the USV cannot get past it.
    "sweep": (
        dict(tether_length_nominal=30.0, tether_length_max=30.0),
        dict(
            vessels=[wide((0.0, -60.0), 90.0, 1.0, 10.0, 40.0)], hrov=(0.0, 0.0, -20.0)
        ),
    ),
    # an 18 m vessel drawing 8 m parks over a resting HROV 15 m deep (L = 22.5 m
    # fixed): with r_tether ≥ r_safe a ring of the tether disk stays clear; the taut
    # tether's point at the draft, ≥ d_xy·8/15 from the USV, closes it.
    "floor": (
        dict(tether_length_max=22.5),
        dict(vessels=[wide((0.0, -60.0), 90.0, 1.0, FLOOR_SIDE, FLOOR_SIDE, 8.0)]),
    ),
    "free": (
        {},
        dict(
            vessels=[wide((0.0, 500.0), 0.0, 1.0, 20.0, 6.0)],
            route=((0.0, 0.0), (300.0, 0.0)),
            hrov_speed=1.2,
        ),
    ),
}


def prove(params, scenario, **kw):
    return jax.device_get(
        P.prove_unavoidable(params, scenario, N_STEPS, grid=GRID, macro=MACRO, **kw)
    )


@pytest.fixture(scope="module")
def cases():
    out = {}
    for name, (overrides, kw) in CASES.items():
        params = Params.create(jnp.float64, **overrides)
        scenario, plain = encounter(**kw)
        out[name] = (params, scenario, plain, prove(params, scenario))
    return out


# ------------------------------------------------------------------- brute force
def hrov_xy(plain, t):
    """HROV (2,) m at t: along the route polyline at hrov_speed, then stopped."""
    pts, s = plain["route"], plain["hrov_speed"] * t
    for a, b in zip(pts[:-1], pts[1:], strict=False):
        seg = np.linalg.norm(b - a)
        if s <= seg:
            return a + (b - a) * (s / seg)
        s -= seg
    return pts[-1]


def radius_floor(points, plain, params, t):
    """(P, N) m, r_tether's floor: the literal r_disc (tests/reference.py) with
    L = L0, at the layers z = 0 and z = −D_i only, and the two ends of each section's
    major axis (θ = 0, π). docs/avoidability.md: r_tether(L_{k−1}) is never smaller
    (test_radius_floor_is_below_r_tether)."""
    p = {key: float(v) for key, v in params.to_dict().items()}
    g = len(points)
    usv = np.concatenate([points, np.zeros((g, 1))], axis=-1)
    hrov = np.tile([*hrov_xy(plain, t), plain["hrov"][2]], (g, 1))
    drafts = np.tile(plain["obs_draft"], (g, 1))
    l0 = np.full(g, p["tether_length_nominal"])
    args = (p["sampling_margin"], p["usv_safety_radius"])
    return disc_radius_literal(usv, hrov, l0, drafts, *args, n_layers=2, n_theta=2)


def clearance_ok(points, plain, params, t):
    """(P,) bool: sd > r_tether's floor to every vessel at t (reference distance)."""
    ok = np.ones(len(points), bool)
    if len(points) == 0:
        return ok
    floor = radius_floor(points, plain, params, t)
    a, b = obstacle_semi_axes(plain["obs_length"], plain["obs_beam"])
    for i in range(len(a)):
        centre = plain["obs_xy"][i] + t * plain["obs_v"][i]
        rel = to_body(points - centre, plain["obs_heading"][i])
        ok &= ellipse_signed_distance_fast(rel, a[i], b[i]) > floor[:, i]
    return ok


def reach_tether_ok(world, plain, params, k):
    """(P,) bool: conditions (R) and (T) at planner step k, exactly."""
    p = {key: float(v) for key, v in params.to_dict().items()}
    dt, t = plain["dt"], k * plain["dt"]
    centre = plain["usv"][:2] + t * plain["current"]
    reach = np.linalg.norm(world - centre, axis=-1) <= p["speed_max"] * t
    l0 = p["tether_length_nominal"]
    length = max(l0, min(p["tether_length_max"], l0 + p["release_rate"] * (k + 1) * dt))
    dz = abs(plain["hrov"][2] - plain["usv"][2])
    d2 = np.sum((world - hrov_xy(plain, t)) ** 2, axis=-1)
    return reach & (d2 < length**2 - dz**2)


def fine_points(proof, m, pad=2):
    """Drift-frame points, FINE per cell side, over window m ± pad cells (none on a
    cell edge)."""
    n = proof.sets.shape[-1]
    u = np.arange(-pad * FINE, (n + pad) * FINE) / FINE
    gx, gy = np.meshgrid(u, u, indexing="ij")
    idx = np.stack([gx, gy], -1).reshape(-1, 2) + proof.offsets[m]
    return proof.origin + proof.cell_size * idx


def reachable_from(proof, m, points, step_reach):
    """(P,) bool: the point is within step_reach m of a closed cell of S_m."""
    h, cells = proof.cell_size, proof.sets[m]
    n = cells.shape[-1]
    base = np.round((points - proof.origin) / h - proof.offsets[m]).astype(int)
    r = int(np.ceil(step_reach / h)) + 1
    out = np.zeros(len(points), bool)
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            idx = base + (di, dj)
            ok = np.all((idx >= 0) & (idx < n), axis=-1)
            idx_c = np.clip(idx, 0, n - 1)
            centre = proof.origin + h * (idx_c + proof.offsets[m])
            gap = np.maximum(np.abs(points - centre) - h / 2, 0.0)
            near = np.hypot(gap[:, 0], gap[:, 1]) <= step_reach
            out |= ok & cells[idx_c[:, 0], idx_c[:, 1]] & near
    return out


def check_transition(proof, plain, params, m):
    """Every exact-safe point at t_{m+1} within u·M·Δt of S_m is in a cell of S_{m+1}.

    Returns the number of such points."""
    macro, dt = proof.macro_steps, plain["dt"]
    k = (m + 1) * macro
    drift = fine_points(proof, m + 1)
    world = drift + k * dt * plain["current"]
    cand = reach_tether_ok(world, plain, params, k)
    cand[cand] = reachable_from(
        proof, m, drift[cand], float(params.speed_max) * macro * dt
    )
    cand[cand] = clearance_ok(world[cand], plain, params, k * dt)
    n = proof.sets.shape[-1]
    idx = np.round(
        (drift[cand] - proof.origin) / proof.cell_size - proof.offsets[m + 1]
    ).astype(int)
    assert np.all((idx >= 0) & (idx < n)), f"safe point outside window {m + 1}"
    assert np.all(proof.sets[m + 1][idx[:, 0], idx[:, 1]]), f"S_{m + 1} misses points"
    return int(cand.sum())


def check_single_time(proof, plain, params):
    """At the proof's step, every point meeting (R) and (T) violates (O)."""
    k, dt = int(proof.step), plain["dt"]
    if k == 0:
        p0 = plain["usv"][None, :2]
        ok = reach_tether_ok(p0, plain, params, 0) & clearance_ok(
            p0, plain, params, 0.0
        )
        assert not ok[0]
        return
    world = fine_points(proof, k // proof.macro_steps) + k * dt * plain["current"]
    cand = reach_tether_ok(world, plain, params, k)
    assert cand.any()
    assert not np.any(clearance_ok(world[cand], plain, params, k * dt))


def check_proof(proof, plain, params):
    assert bool(proof.proven) and bool(proof.valid)
    m_end = int(proof.step) // proof.macro_steps
    assert int(proof.step) % proof.macro_steps == 0
    assert not proof.sets[m_end].any(), "the final set is not empty"
    if int(proof.step) > 0:
        p0 = plain["usv"][:2]
        i0 = np.round((p0 - proof.origin) / proof.cell_size).astype(int)
        assert proof.sets[0][i0[0], i0[1]], "S_0 does not contain p_0"
        assert proof.sets[0].sum() == 1
    checked = sum(check_transition(proof, plain, params, m) for m in range(m_end))
    if P.ARGUMENTS[int(proof.argument)] == "single-time":
        check_single_time(proof, plain, params)
    return checked


# ------------------------------------------------------------------------- tests
@pytest.mark.slow
@pytest.mark.parametrize("name", ["speed", "release", "reach", "sweep", "floor"])
def test_unavoidable_encounters_are_proven_and_reverified(cases, name):
    params, _, plain, proof = cases[name]
    checked = check_proof(proof, plain, params)
    if name == "sweep":
        assert P.ARGUMENTS[int(proof.argument)] == "propagated"
        assert proof.safe_cells.min() > 0  # no single time would do
        assert checked > 1000  # the transition checks were not vacuous


def test_causes(cases):
    """Each proof fails without its cause: more speed, instant release, more tether."""
    _, speed_sc, speed_plain, _ = cases["speed"]
    fast = Params.create(
        tether_length_nominal=100.0, tether_length_max=100.0, speed_max=5.0
    )
    assert not prove(fast, speed_sc).proven
    # More tether does not help: a slacker tether's own radius reaches the vessel.
    long = Params.create(tether_length_nominal=110.0, tether_length_max=110.0)
    check_proof(prove(long, speed_sc), speed_plain, long)
    _, release_sc, plain, proof = cases["release"]
    assert not prove(Params.create(release_rate=10.0), release_sc).proven
    faster = Params.create(speed_max=3.0)  # the speed limit is not what binds
    result = prove(faster, release_sc)
    check_proof(result, plain, faster)
    _, reach_sc, _, _ = cases["reach"]
    assert not prove(Params.create(), reach_sc).proven
    _, sweep_sc, _, _ = cases["sweep"]
    assert not prove(Params.create(tether_length_nominal=30.0), sweep_sc).proven


def test_floor_is_what_proves_the_parked_vessel(cases):
    """The same vessel drawing 2 m: the floor at the draft is below r_safe near the
    disk's edge, and nothing is proven (with r_tether ≥ r_safe alone the draft would
    not matter)."""
    params, _, _, proof = cases["floor"]
    assert bool(proof.proven)
    vessel = wide((0.0, -60.0), 90.0, 1.0, FLOOR_SIDE, FLOOR_SIDE, 2.0)
    shallow, _ = encounter(vessels=[vessel])
    assert not bool(prove(params, shallow).proven)


def test_radius_floor_is_below_r_tether(rng):
    """P.radius_floor ≤ the brute force's floor (literal r_disc at L0, layers 0 and
    −D, θ = 0, π) ≤ r_tether of any L ≥ L0, in both envelope modes and for an odd
    N_θ; the states include taut (L < d) and slack tethers and drafts below the HROV."""
    g, n = 400, 2
    params = Params.create(jnp.float64)
    l0 = float(params.tether_length_nominal)
    depth = rng.uniform(3.0, 30.0, g)
    d_xy = rng.uniform(0.0, 60.0, g) * rng.choice([0.3, 1.0], g)
    angle = rng.uniform(-np.pi, np.pi, g)
    usv = np.zeros((g, 3))
    usv[:, :2] = rng.uniform(-50.0, 50.0, (g, 2))
    hrov = usv + np.stack([d_xy * np.cos(angle), d_xy * np.sin(angle), -depth], -1)
    length = l0 + rng.uniform(0.0, 40.0, g) * rng.choice([0.0, 0.02, 1.0], g)
    drafts = rng.uniform(0.3, 12.0, (g, n))
    brute = disc_radius_literal(
        usv, hrov, np.full(g, l0), drafts, float(params.sampling_margin),
        float(params.usv_safety_radius), n_layers=2, n_theta=2,
    )  # fmt: skip
    for i in range(g):
        scenario, _ = encounter(hrov=tuple(hrov[i]), usv=tuple(usv[i]))
        scenario = dataclasses.replace(
            scenario,
            obstacles=dataclasses.replace(scenario.obstacles, draft=drafts[i]),
        )
        with jax.enable_x64(True):
            floor = np.asarray(P.radius_floor(params, scenario, d_xy[i], d_xy[i]))
        assert np.all(floor <= brute[i] + 1e-6), (i, floor, brute[i])
        for mode, n_theta, layers in (("sampled", 360, 10), ("exact", 360, 2),
                                      ("sampled", 7, 3)):  # fmt: skip
            with jax.enable_x64(True):
                r = np.asarray(
                    disc_radius(
                        usv[i], hrov[i], length[i], drafts[i],
                        params.sampling_margin, params.usv_safety_radius,
                        n_layers=layers, n_theta=n_theta, mode=mode,
                    )
                )  # fmt: skip
            assert np.all(floor <= r + 1e-6), (i, mode, floor, r)
            if n_theta % 2 == 0:
                assert np.all(brute[i] <= r + 1e-6), (i, mode, brute[i], r)


def test_avoidable_encounter_is_undecided(cases):
    _, _, _, proof = cases["free"]
    assert not bool(proof.proven) and bool(proof.valid)
    assert int(proof.step) == -1 and int(proof.argument) == P.ARG_NONE
    assert proof.reach_cells.min() > 0
    record = P.proof_record(proof)
    assert record["class"] == "undecided" and record["step"] is None


def test_start_violation_is_step_zero():
    scenario, plain = encounter(vessels=[wide((30.0, 0.0), 0.0, 0.0)])
    params = Params.create()
    proof = prove(params, scenario)
    assert int(proof.step) == 0 and P.ARGUMENTS[int(proof.argument)] == "single-time"
    check_proof(proof, plain, params)


def test_proof_record_is_json(cases):
    record = P.proof_record(cases["sweep"][3])
    json.dumps(record)
    assert record["class"] == "unavoidable" and record["argument"] == "propagated"
    assert record["time_s"] == pytest.approx(record["step"] * 0.1)
    assert record["cell_half_diagonal_m"] == pytest.approx(
        record["cell_size_m"] / math.sqrt(2)
    )
    assert record["grid_cells"] == [GRID, GRID] and record["unchecked_cells"] == 0


def test_batch_and_float32_agree(cases):
    names = list(CASES)
    scen = jax.tree.map(lambda *x: jnp.stack(x), *(cases[n][1] for n in names))
    pars = jax.tree.map(lambda *x: jnp.stack(x), *(cases[n][0] for n in names))
    batch = jax.device_get(
        P.prove_unavoidable_batch(pars, scen, N_STEPS, grid=GRID, macro=MACRO)
    )
    for i, name in enumerate(names):
        one = cases[name][3]
        for field in ("proven", "step", "argument", "sets", "offsets", "cell_size"):
            np.testing.assert_array_equal(getattr(batch, field)[i], getattr(one, field))
    f32 = lambda t: jax.tree.map(  # noqa: E731
        lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, t
    )
    for name in names:
        params, scenario, _, one = cases[name]
        low = prove(f32(params), f32(scenario))
        assert bool(low.proven) == bool(one.proven)
        assert abs(int(low.step) - int(one.step)) <= MACRO
        assert low.cell_size.dtype == np.float64


def test_nan_and_unbounded_speed_are_never_proven(cases):
    params, scenario, _, _ = cases["reach"]
    bad = dataclasses.replace(scenario, current=jnp.array([jnp.nan, 0.0]))
    assert not prove(params, bad).proven
    lag = dataclasses.replace(scenario, surge_time_constant=jnp.asarray(0.04))
    assert not prove(params, lag, model="first-order").proven  # α = 2.5: unbounded
    assert prove(params, scenario, model="first-order").proven  # α = 0.05 ≤ 1


def test_speed_bound_first_order():
    params = Params.create()
    # the command bound is the simulator's enforced u_max·(1 + SPEED_TOLERANCE)
    top = 1.3 * (1 + SPEED_TOLERANCE)
    for tau, want in ((2.0, top), (0.1, top), (0.08, None), (0.05, math.inf)):
        scenario, _ = encounter(surge_time_constant=tau)
        got = float(P.speed_bound(scenario, params, "first-order"))
        if want is None:  # 1 < α < 2: the worst command sequence stays below
            alpha, u, worst = 0.1 / tau, 0.0, 0.0
            for k in range(200):
                u = (1 - alpha) * u + alpha * (1.3 if k % 2 == 0 else -1.3)
                worst = max(worst, abs(u))
            assert worst <= got + 1e-12 and got < top * alpha / (2 - alpha) + 1e-12
        else:
            assert got == want
    assert float(P.speed_bound(scenario, params, "kinematic")) == pytest.approx(top)


def test_dilation_matches_brute_force(rng):
    for _ in range(20):
        h, reach = rng.uniform(0.3, 2.0), rng.uniform(0.0, 5.0)
        h = max(h, reach / (P.KERNEL_CELLS - 1))
        kernel = np.asarray(P._kernel(jnp.asarray(reach), jnp.asarray(h)))
        cells = np.zeros((40, 40), bool)
        cells[8:32, 8:32] = rng.random((24, 24)) < 0.03
        got = np.asarray(P._dilate(jnp.asarray(cells), jnp.asarray(kernel)))
        want = np.zeros_like(cells)
        grid_i, grid_j = np.indices(cells.shape)
        for i, j in zip(*np.nonzero(cells), strict=True):
            gi = np.maximum(np.abs(grid_i - i) - 1, 0) * h
            gj = np.maximum(np.abs(grid_j - j) - 1, 0) * h
            want |= np.hypot(gi, gj) <= reach
        np.testing.assert_array_equal(got, want)


def test_obstacle_hits_are_proven_and_tight(rng):
    """A hit means sd ≤ threshold (reference distance); sd < threshold − 1e-3 hits."""
    n = 4000
    length, beam = rng.uniform(2.0, 150.0, 2), rng.uniform(1.0, 50.0, 2)
    obstacles = Obstacles(
        position=jnp.zeros((2, 3)),
        velocity=jnp.zeros((2, 2)),
        heading=jnp.asarray(rng.uniform(-np.pi, np.pi, 2)),
        length=jnp.asarray(length),
        beam=jnp.asarray(beam),
        draft=jnp.ones(2),
        active=jnp.array([True, True]),
    )
    xy = jnp.asarray(rng.normal(0, 20, (2, 2)))
    points = rng.uniform(-140, 140, (n, 2))
    for threshold, capacity in ((4.3, n), (4.3, n // 4), (0.5, n), (-1.0, n)):
        # per (point, obstacle) thresholds: the second obstacle's 1.5 m larger
        limit = threshold + np.array([0.0, 1.5]) + np.zeros((n, 1))
        hits, misses = jax.jit(P._obstacle_hits, static_argnums=5)(
            jnp.asarray(points), jnp.ones(n, bool), obstacles, xy, jnp.asarray(limit),
            capacity,
        )  # fmt: skip
        hits = np.asarray(hits)
        a, b = obstacle_semi_axes(length, beam)
        for i in range(2):
            rel = to_body(points - np.asarray(xy[i]), float(obstacles.heading[i]))
            sd = ellipse_signed_distance_fast(rel, a[i], b[i])
            assert np.all(sd[hits[:, i]] <= limit[0, i] + 1e-9)
            if capacity == n and limit[0, i] >= 0:
                assert np.all(hits[sd < limit[0, i] - 1e-3, i])
        if capacity == n:
            assert int(misses) == 0


@settings(max_examples=8)
@given(
    depth=st.floats(5.0, 25.0),
    spare=st.floats(1.0, 10.0),
    extra=st.floats(0.0, 50.0),
    speed=st.floats(0.0, 1.0),
    course=st.floats(-math.pi, math.pi),
    current=st.floats(0.0, 0.25),
    current_dir=st.floats(-math.pi, math.pi),
    bearing=st.floats(-math.pi, math.pi),
    size=st.floats(5.0, 100.0),
)
def test_far_encounters_are_never_proven(
    depth, spare, extra, speed, course, current, current_dir, bearing, size
):
    """A USV that stays above the HROV is safe when every vessel is 200 m away."""
    run = 90.0 * speed
    route = ((0.0, 0.0), (400 * math.cos(course), 400 * math.sin(course)))
    end = np.array(route[1]) * run / 400
    where = end / 2 + (300 + size + run / 2) * np.array(
        [math.cos(bearing), math.sin(bearing)]
    )
    scenario, _ = encounter(
        vessels=[wide(tuple(where), 30.0, 0.0, size, size / 3)],
        hrov=(0, 0, -depth),
        route=route,
        hrov_speed=speed,
        current=(current * math.cos(current_dir), current * math.sin(current_dir)),
    )
    params = Params.create(
        tether_length_nominal=depth + spare, tether_length_max=depth + spare + extra
    )
    proof = prove(params, scenario)
    assert bool(proof.valid) and not bool(proof.proven)


def plain_of(scenario):
    """The plain dict of a generated (host) Scenario, for the brute force."""
    obs, active = scenario.obstacles, np.asarray(scenario.obstacles.active)
    count = int(scenario.route_count)
    return dict(
        usv=np.asarray(scenario.usv_position, float),
        hrov=np.asarray(scenario.hrov_position, float),
        route=np.asarray(scenario.route, float)[:count],
        hrov_speed=float(scenario.hrov_speed),
        dt=float(scenario.dt),
        current=np.asarray(scenario.current, float),
        obs_xy=np.asarray(obs.position)[active, :2],
        obs_v=np.asarray(obs.velocity)[active],
        obs_heading=np.asarray(obs.heading)[active],
        obs_length=np.asarray(obs.length)[active],
        obs_beam=np.asarray(obs.beam)[active],
        obs_draft=np.asarray(obs.draft)[active],
    )


@pytest.mark.slow
def test_generated_proofs_reverify():
    """Proofs on generated encounters with big vessels (1-3, routes, a current)."""
    from ttavo_jax.sim.encounters import EncounterSpec, generate_batch

    spec = EncounterSpec(
        length=(60.0, 150.0),
        hrov_depth=(15.0, 30.0),
        current_speed=(0.0, 0.3),
        route_turns=(0, 1),
    )
    scen, _ = generate_batch(spec, 6, np.arange(24), 60.0, 0.1, np.float64)
    params = Params.create(jnp.float64)
    batch = jax.device_get(
        P.prove_unavoidable_batch(params, scen, 600, grid=GRID, macro=MACRO)
    )
    seen = set()
    for i in range(24):
        one = jax.tree.map(lambda x, i=i: x[i], batch)
        if bool(one.proven):
            check_proof(one, plain_of(jax.tree.map(lambda x, i=i: x[i], scen)), params)
            seen.add((P.ARGUMENTS[int(one.argument)], int(one.step) > 0))
    assert {("single-time", True), ("single-time", False), ("propagated", True)} <= seen
