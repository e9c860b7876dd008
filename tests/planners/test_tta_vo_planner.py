"""plan_step (Algorithm 1) and LOS guidance vs rules written out here.

docs/method.md §3.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref

from ttavo_jax.core import guidance
from ttavo_jax.core.types import Config, Params
from ttavo_jax.planners.tta_vo import vo
from ttavo_jax.planners.tta_vo.planner import (
    command_heading,
    heading_window,
    plan_step,
    window_size,
)

DT = 0.1
PARAMS = Params.create(dtype=jnp.float64)
SAFE_ABOVE, FORBIDDEN_BELOW = 0.05, -1e-4  # docs/method.md §2 band


@functools.lru_cache
def batched_plan(config: Config):
    """jit(vmap(plan_step)) over (obs, memory), one compile per config."""
    return jax.jit(
        jax.vmap(functools.partial(plan_step, config), in_axes=(None, 0, 0, None))
    )


def run_batch(config, params, states, scenario, dtype=jnp.float64):
    obs, memory = scenario.make_state(states, dtype)
    out, mem = batched_plan(config)(params, obs, memory, jnp.asarray(DT, dtype))
    as_np = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    return as_np(out), as_np(mem)


def pdict(params: Params) -> dict[str, float]:
    return params.to_dict()


# ------------------------------------------------------------------ LOS guidance
def test_los_nominal_vs_reference(rng):
    n = 5000
    p_u = rng.uniform(-50, 50, (n, 3))
    p_h = p_u + np.concatenate(
        [rng.normal(size=(n, 2)) * 10 ** rng.uniform(-3, 2, (n, 1)), -np.ones((n, 1))],
        -1,
    )
    p_h[:500, :2] = p_u[:500, :2]  # d_xy = 0: the route direction
    route = rng.normal(size=(n, 2))
    route /= np.linalg.norm(route, axis=1, keepdims=True)
    v, psi, u = (
        np.asarray(x)
        for x in jax.vmap(guidance.los_nominal, (0, 0, 0, None))(
            p_u, p_h, route, PARAMS
        )
    )
    p = pdict(PARAMS)
    want_v, want_psi, want_u = ref.los_nominal(
        p_u,
        p_h,
        route,
        p["cruise_speed"],
        p["distance_gain"],
        p["tracking_distance"],
        p["speed_min"],
        p["speed_max"],
    )
    ref.assert_close(psi, want_psi, 0, 1e-14, "ψ_nom")
    ref.assert_close(u, want_u, 1e-15, 0, "u_nom")
    ref.assert_close(v, want_v, 0, 1e-14, "v_nom")
    np.testing.assert_allclose(
        np.stack([np.cos(psi[:500]), np.sin(psi[:500])], -1), route[:500], atol=1e-15
    )
    # Heading towards the HROV.
    delta = p_h[500:, :2] - p_u[500:, :2]
    assert np.all(np.sum(v[500:] * delta, axis=1) > 0)
    # Saturation: u_max far away; with k_d = 2, u_min within 0.45 m of the HROV.
    d_xy = np.linalg.norm(p_h[:, :2] - p_u[:, :2], axis=1)
    np.testing.assert_array_equal(u[d_xy == 0], 1.2 + 0.25 * (0 - 1.0))
    assert np.all(u[d_xy > 1.4] == p["speed_max"])
    mid = (d_xy > 0.2) & (d_xy < 1.3)
    ref.assert_close(u[mid], 1.2 + 0.25 * (d_xy[mid] - 1.0), 1e-15, 0, "unsaturated")
    steep = Params.create(distance_gain=2.0)
    u2 = np.asarray(
        jax.vmap(guidance.los_nominal, (0, 0, 0, None))(p_u, p_h, route, steep)[2]
    )
    assert np.all(u2[d_xy < 0.44] == p["speed_min"]) and np.any(d_xy < 0.44)
    assert np.all(u2[d_xy > 1.06] == p["speed_max"])


# --------------------------------------------------------------- reference decision
def reference_step(config: Config, params: Params, state: dict, out) -> dict:
    """Algorithm 1 written out, from the returned forbidden mask (one state).

    Returns a dict with ``skip`` (a borderline state, not comparable) or the expected
    mode, command, tether length and release flag. The nominal decision uses the
    brute-force VO clearance of v_nom (reference.segment_clearance) and the literal
    r_disc; the candidate decision uses ``out.forbidden`` and the V_adm / V_tet /
    J rules below.
    """
    p = pdict(params)
    n_obs = state["obs_length"].shape[0]
    # LOS nominal and the candidate grid (docs/method.md §3, step 2).
    v_nom, psi_nom, _ = ref.los_nominal(
        state["usv_position"],
        state["hrov_position"],
        state["route_direction"],
        p["cruise_speed"],
        p["distance_gain"],
        p["tracking_distance"],
        p["speed_min"],
        p["speed_max"],
    )
    headings, _, vel = ref.candidate_grid(
        psi_nom,
        config.heading_samples,
        p["heading_resolution_deg"],
        p["speed_min"],
        p["speed_max"],
        config.speed_samples,
        config.heading_side,
    )
    # r_disc (literal, or r_fixed) and the centre-distance risk set.
    if config.planner == "basic-vo":
        r_disc = np.full(n_obs, p["fixed_domain_radius"])
    else:
        r_disc = ref.disc_radius_literal(
            state["usv_position"][None],
            state["hrov_position"][None],
            np.array([state["tether_length"]]),
            state["obs_draft"][None],
            p["sampling_margin"],
            p["usv_safety_radius"],
            config.depth_layers,
            config.boundary_samples,
        )[0]
    rel = state["usv_position"][:2] - state["obs_position"][:, :2]
    centre = np.linalg.norm(rel, axis=1)
    if config.risk_screening == "center" and np.any(
        np.abs(centre - p["risk_distance"]) < 1e-9
    ):
        return dict(skip="risk distance")
    a, b = ref.obstacle_semi_axes(state["obs_length"], state["obs_beam"])
    if config.risk_screening == "center":
        in_risk = (centre < p["risk_distance"]) & state["obs_active"]
    else:  # sd(p_USV, D_obs) − r_disc < d_risk
        sd0 = ref.ellipse_signed_distance_dense(
            ref.to_body(rel, state["obs_heading"]), a, b
        )
        if np.any(np.abs(sd0 - r_disc - p["risk_distance"]) < 1e-6):
            return dict(skip="risk distance")
        in_risk = (sd0 - r_disc < p["risk_distance"]) & state["obs_active"]
    # Is v_nom ∈ V_forb? Brute force against the risk set.
    clr, _ = ref.segment_clearance(
        rel,
        v_nom - state["obs_velocity"],
        p["horizon"],
        a,
        b,
        r_disc,
        heading=state["obs_heading"],
    )
    worst = np.min(np.where(in_risk, clr, np.inf))
    if FORBIDDEN_BELOW < worst < SAFE_ABOVE:
        return dict(skip="v_nom in the band")
    nominal_forbidden = worst <= FORBIDDEN_BELOW
    # Tether rule (eq. tether_update).
    d_uh = np.linalg.norm(state["hrov_position"] - state["usv_position"])
    l_prev = state["tether_length"]
    if abs(d_uh - p["release_threshold"] * l_prev) < 1e-9:
        return dict(skip="release threshold")
    enabled = config.planner == "tta-vo"
    l_new, release, _ = ref.tether_update(
        l_prev,
        not nominal_forbidden,
        d_uh,
        p["tether_length_nominal"],
        p["tether_length_max"],
        p["release_threshold"],
        p["release_rate"],
        p["recovery_rate"],
        DT,
    )
    if not enabled:
        l_new, release = l_prev, False
    if (
        config.recovery_guard
        and not nominal_forbidden
        and l_prev > p["tether_length_nominal"]
    ):
        l_new = max(l_new, min(l_prev, d_uh / p["release_threshold"]))
    expected = dict(
        skip=None,
        r_disc=r_disc,
        in_risk=in_risk,
        release=bool(release),
        tether_length=float(l_new),
        v_nom=v_nom,
    )
    if not nominal_forbidden:
        expected.update(mode=0, v_cmd=v_nom)
        return expected
    # V_adm (heading window), V_pre, V_tet and J (eq. select).
    window = np.abs(ref.wrap(headings - state["heading_cmd"])) <= p["heading_step_max"]
    if np.any(
        np.abs(
            np.abs(ref.wrap(headings - state["heading_cmd"])) - p["heading_step_max"]
        )
        < 1e-12
    ):
        return dict(skip="heading window edge")
    admissible = np.broadcast_to(window[:, None], vel.shape[:2])
    pre = admissible & ~out.forbidden
    e_uh, d_xy = ref.separation_direction(
        state["usv_position"], state["hrov_position"], state["separation_dir"]
    )
    l_ava = ref.available_length(l_prev, p["tether_length_max"], p["release_rate"], DT)
    height = abs(state["usv_position"][2] - state["hrov_position"][2])
    cxy = ref.c_xy(l_ava, height, d_xy, DT)
    excess = np.sum((vel - state["hrov_velocity"]) * e_uh, -1) - cxy
    if release and np.any(pre & (np.abs(excess) < 1e-9)):
        return dict(skip="V_tet boundary")
    safe = pre & (excess <= 0) if release else pre
    cost = (
        p["weight_tracking"] * np.sum((vel - v_nom) ** 2, -1)
        + p["weight_smoothness"] * np.sum((vel - state["usv_velocity"]) ** 2, -1)
        + p["weight_speed"]
        * (np.linalg.norm(vel, axis=-1) - np.linalg.norm(v_nom)) ** 2
    )
    choice = safe
    if config.tether_constraint == "soft" and release and pre.any() and not safe.any():
        choice = pre
        cost = cost + 1000.0 * np.maximum(excess, 0.0)
    expected.update(choice=choice, cost=cost, velocities=vel, admissible=admissible)
    if choice.any():
        expected.update(mode=1, best_cost=cost[choice].min())
    else:
        expected.update(mode=2)
        if config.emergency == "stop":
            expected.update(v_cmd=np.zeros(2))
    return expected


def check_against_reference(config, params, states, out, mem, scenario):
    """Compare every non-borderline state; returns per-mode counts."""
    n = len(states["tether_length"])
    counts = np.zeros(3, int)
    skipped = 0
    for i in range(n):
        s = scenario.take(states, i)
        o = jax.tree_util.tree_map(lambda x, i=i: x[i], out)
        want = reference_step(config, params, s, o)
        if want["skip"]:
            skipped += 1
            continue
        ctx = f"state {i}: {want.get('mode')} vs {o.mode}"
        ref.assert_close(o.r_disc, want["r_disc"], 1e-9, 1e-9, "r_disc " + ctx)
        np.testing.assert_array_equal(o.in_risk, want["in_risk"], ctx)
        ref.assert_close(o.velocity_nom, want["v_nom"], 0, 1e-12, "v_nom " + ctx)
        assert int(o.mode) == want["mode"], ctx
        assert bool(o.release) == want["release"], ctx
        ref.assert_close(o.tether_length, want["tether_length"], 1e-15, 0, "L " + ctx)
        if "v_cmd" in want:
            ref.assert_close(o.velocity_cmd, want["v_cmd"], 0, 1e-12, "v_cmd " + ctx)
        if want["mode"] == 2 and config.emergency == "max-clearance":
            # An admissible candidate of the grid (docs/method.md §3 extension); zero
            # speed only when V_adm itself is empty.
            if want["admissible"].any():
                dist = np.linalg.norm(want["velocities"] - o.velocity_cmd, axis=-1)
                j, k = np.unravel_index(np.argmin(dist), dist.shape)
                assert dist[j, k] < 1e-12 and want["admissible"][j, k], ctx
            else:
                np.testing.assert_array_equal(o.velocity_cmd, 0.0, ctx)
        if want["mode"] == 1:
            # The command is a candidate of the reference choice set with minimal J.
            dist = np.linalg.norm(want["velocities"] - o.velocity_cmd, axis=-1)
            j, k = np.unravel_index(np.argmin(dist), dist.shape)
            assert dist[j, k] < 1e-12, ctx
            assert want["choice"][j, k], ctx + ": command outside V_safe"
            assert want["cost"][j, k] <= want["best_cost"] + 1e-12, ctx + ": not argmin"
        speed = np.linalg.norm(o.velocity_cmd)
        want_heading = (
            np.arctan2(o.velocity_cmd[1], o.velocity_cmd[0])
            if speed > 0
            else s["heading_cmd"]
        )
        ref.assert_close(o.heading_cmd, want_heading, 0, 1e-12, "ψ_cmd " + ctx)
        ref.assert_close(mem.heading_cmd[i], o.heading_cmd, 0, 0, "memory ψ " + ctx)
        ref.assert_close(mem.tether_length[i], o.tether_length, 0, 0, "memory L " + ctx)
        counts[want["mode"]] += 1
    return counts, skipped


@pytest.mark.parametrize(
    "variant",
    [
        dict(),
        dict(heading_side="both", tether_constraint="soft", recovery_guard=True),
        dict(planner="planar-vo"),
        dict(planner="basic-vo"),
        dict(
            risk_screening="domain",
            emergency="max-clearance",
            tether_constraint="soft",
            recovery_guard=True,
        ),
    ],
    ids=["tta-vo", "both+soft+guard", "planar-vo", "basic-vo", "all-extensions"],
)
@pytest.mark.slow
def test_plan_step_matches_algorithm_1(batch, scenario, variant):
    """Mode, release, L_tet, r_disc, risk set and the argmin of J vs the rules."""
    config = Config(**variant)
    params = PARAMS
    if variant.get("tether_constraint") == "soft":
        params = Params.create(dtype=jnp.float64, weight_speed=0.3)
    states = batch
    out, mem = run_batch(config, params, states, scenario)
    for leaf in jax.tree_util.tree_leaves((out, mem)):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    counts, skipped = check_against_reference(
        config, params, states, out, mem, scenario
    )
    print(f"{variant}: modes {counts}, skipped {skipped}")
    assert skipped <= 8
    assert counts[0] >= 3 and counts[1] >= 3, counts  # both paths exercised


def test_emergency_stop(scenario):
    """USV inside an obstacle's expanded domain: V_safe = ∅, zero speed, ψ kept."""
    states = _single_state(obstacle_xy=(3.0, 0.0), obstacle_heading=0.3)
    states["heading_cmd"][:] = 0.25
    out, mem = run_batch(Config(), PARAMS, states, scenario)
    assert out.forbidden.all()
    assert int(out.mode[0]) == 2
    np.testing.assert_array_equal(out.velocity_cmd[0], [0.0, 0.0])
    assert out.speed_cmd[0] == 0.0
    assert out.heading_cmd[0] == 0.25 and mem.heading_cmd[0] == 0.25


def test_emergency_max_clearance(scenario):
    """emergency="max-clearance": an admissible candidate, mode 2, nonzero speed."""
    states = _single_state(obstacle_xy=(3.0, 0.0), obstacle_heading=0.3)
    config = Config(emergency="max-clearance")
    out, _ = run_batch(config, PARAMS, states, scenario)
    assert int(out.mode[0]) == 2
    v = out.velocity_cmd[0]
    assert np.linalg.norm(v) > 0
    psi = np.arctan2(v[1], v[0])
    assert abs(ref.wrap(psi - states["heading_cmd"][0])) <= 0.1 + 1e-12


def _single_state(
    obstacle_xy=(100.0, 0.0),
    obstacle_heading=np.pi,
    speed=0.75,
    active=True,
    tether_length=22.5,
    hrov=(3.0, 0.0, -15.0),
):
    """The paper's vessel 1 (12 × 7 × 2 m) at ``obstacle_xy`` in slot 0 of 3 (slots 1-2
    inactive, on top of the USV, so they would forbid everything if counted);
    one state, batch 1.
    """
    heading = np.array([[obstacle_heading, 0.0, 1.0]])
    return dict(
        usv_position=np.zeros((1, 3)),
        usv_velocity=np.array([[1.0, 0.0]]),
        hrov_position=np.array([hrov], float),
        hrov_velocity=np.array([[1.2, 0.0]]),
        route_direction=np.array([[1.0, 0.0]]),
        obs_position=np.array(
            [[[obstacle_xy[0], obstacle_xy[1], 0.0], [1, 0, 0], [0, 0, 0]]]
        ),
        obs_velocity=speed * np.stack([np.cos(heading), np.sin(heading)], -1),
        obs_heading=heading,
        obs_length=np.array([[12.0, 4.0, 4.5]]),
        obs_beam=np.array([[7.0, 2.0, 2.5]]),
        obs_draft=np.array([[2.0, 1.0, 1.5]]),
        obs_active=np.array([[active, False, False]]),
        tether_length=np.array([tether_length]),
        heading_cmd=np.array([0.0]),
        separation_dir=np.array([[-1.0, 0.0]]),
    )


def _edge_states():
    """d_xy = 0, over-stretched, emergency (USV inside D̄), head-on: batch of 4."""
    cases = [
        _single_state(hrov=(0.0, 0.0, -15.0), obstacle_xy=(15.0, 2.0)),
        _single_state(hrov=(0.0, 0.0, -30.0)),
        _single_state(obstacle_xy=(3.0, 0.0), obstacle_heading=0.3),
        _single_state(obstacle_xy=(20.0, 0.0)),
    ]
    return {k: np.concatenate([c[k] for c in cases]) for k in cases[0]}


N_RANDOM = 60  # + 4 edge states: every batched test uses one batch shape (one compile)


@pytest.fixture(scope="module")
def batch(scenario):
    """60 random states (conftest.random_states) followed by the 4 edge states."""
    rng = np.random.default_rng(11)
    states = scenario.random_states(rng, N_RANDOM)
    edge = _edge_states()
    return {k: np.concatenate([states[k], edge[k]]) for k in states}


def test_nominal_safe_gives_mode_0(scenario):
    """Nothing in the risk set: v_safe = v_nom exactly; L recovers towards L0."""
    for kw in (
        dict(obstacle_xy=(60.0, 0.0)),
        dict(obstacle_xy=(5.0, 0.0), active=False),
    ):
        states = _single_state(tether_length=25.0, **kw)
        out, mem = run_batch(Config(), PARAMS, states, scenario)
        assert int(out.mode[0]) == 0 and not out.release[0]
        np.testing.assert_array_equal(out.velocity_cmd[0], out.velocity_nom[0])
        want_v, _, _ = ref.los_nominal(
            np.zeros(3),
            np.array([3.0, 0.0, -15.0]),
            np.array([1.0, 0.0]),
            1.2,
            0.25,
            1.0,
            0.1,
            1.3,
        )
        ref.assert_close(out.velocity_nom[0], want_v, 0, 1e-15, "v_nom")
        assert not out.forbidden.any()
        assert out.tether_length[0] == pytest.approx(25.0 - 0.2 * DT, abs=1e-12)


def test_head_on_obstacle_is_avoided(scenario):
    """The paper's vessel 1 head-on, 20 m ahead: v_nom forbidden, mode 1 or 2."""
    states = _single_state(obstacle_xy=(20.0, 0.0))
    out, _ = run_batch(Config(), PARAMS, states, scenario)
    assert out.in_risk[0, 0]
    assert int(out.mode[0]) in (1, 2)
    assert out.forbidden[0, 0].all()  # the nominal heading is blocked at every speed
    assert not np.allclose(out.velocity_cmd[0], out.velocity_nom[0])
    if int(out.mode[0]) == 1:
        v = out.velocity_cmd[0]
        assert abs(ref.wrap(np.arctan2(v[1], v[0]) - 0.0)) <= 0.1 + 1e-12


@pytest.mark.parametrize("planner", ["tta-vo", "basic-vo"])
def test_grazing_obstacle_blocks_nominal(scenario, planner):
    """A 2 × 2 m vessel at (14, b), heading 0, going astern at 2 m/s: the USV's
    nominal path (along +x at 1.3 m/s) grazes its domain D_obs in 4.2 s."""
    b = np.sqrt(3.0)  # √3·B/2 with B = 2
    states = _single_state(obstacle_xy=(14.0, b), obstacle_heading=0.0)
    states["obs_velocity"][0, 0] = [-2.0, 0.0]
    states["obs_length"][0, 0] = states["obs_beam"][0, 0] = 2.0
    out, _ = run_batch(Config(planner=planner), PARAMS, states, scenario)
    np.testing.assert_allclose(out.velocity_nom[0], [1.3, 0.0], atol=1e-15)
    r = out.r_disc[0, 0]
    clr, dmin = ref.segment_clearance(
        np.array([[-14.0, -b]]), out.velocity_nom[0] - [-2.0, 0.0], 8.5, b, b, r
    )
    assert dmin[0] < 1e-12 and clr[0] <= -r + 1e-12  # the path touches D_obs
    assert int(out.mode[0]) != 0, f"v_nom accepted although its clearance is {clr[0]}"


def test_variants_domain_radius_and_tether(batch, scenario):
    states = batch
    params = Params.create(dtype=jnp.float64, fixed_domain_radius=7.25)
    outs = {
        name: run_batch(Config(planner=name), params, states, scenario)[0]
        for name in ("tta-vo", "planar-vo", "basic-vo")
    }
    np.testing.assert_array_equal(outs["basic-vo"].r_disc, 7.25)
    np.testing.assert_array_equal(outs["tta-vo"].r_disc, outs["planar-vo"].r_disc)
    want = ref.disc_radius_literal(
        states["usv_position"],
        states["hrov_position"],
        states["tether_length"],
        states["obs_draft"],
        1.0,
        5.0,
        10,
        360,
    )
    ref.assert_close(outs["tta-vo"].r_disc, want, 1e-9, 0, "tta-vo r_disc")
    for name in ("planar-vo", "basic-vo"):
        assert not outs[name].release.any()
        np.testing.assert_array_equal(outs[name].tether_length, states["tether_length"])
    assert outs["tta-vo"].release.any()  # the release path is reachable


def test_edge_states_are_finite(scenario):
    """d_xy = 0 (USV above the HROV) and L ≤ d (over-stretched) give finite output."""
    cases = [
        _single_state(hrov=(0.0, 0.0, -15.0), obstacle_xy=(15.0, 2.0)),  # d_xy = 0
        _single_state(hrov=(0.0, 0.0, -30.0), tether_length=22.5),  # L < d, d_xy = 0
        _single_state(hrov=(20.0, 5.0, -15.0), tether_length=22.5, obstacle_xy=(12, 0)),
        _single_state(hrov=(15.0, 20.0, -15.0), tether_length=0.5 * 29.15),
    ]
    for states in cases:
        for config in (Config(), Config(emergency="max-clearance")):
            out, mem = run_batch(config, PARAMS, states, scenario)
            for leaf in jax.tree_util.tree_leaves((out, mem)):
                assert np.all(np.isfinite(np.asarray(leaf, float))), (states, leaf)
            assert int(out.mode[0]) in (0, 1, 2)
    out, _ = run_batch(Config(), PARAMS, cases[0], scenario)
    ref.assert_close(
        out.velocity_nom[0] / np.linalg.norm(out.velocity_nom[0]),
        [1.0, 0.0],
        0,
        1e-15,
        "route direction at d_xy = 0",
    )
    out, _ = run_batch(Config(), PARAMS, cases[1], scenario)
    assert out.overstretched[0]


def test_window_headings_same_decisions(batch, scenario):
    """Config.window_headings = window_size(params) decides like the full fan."""
    states = batch
    full, _ = run_batch(Config(), PARAMS, states, scenario)
    win, _ = run_batch(
        Config(window_headings=window_size(PARAMS)), PARAMS, states, scenario
    )
    assert not win.window_overflow.any()
    np.testing.assert_array_equal(win.mode, full.mode)
    np.testing.assert_array_equal(win.velocity_cmd, full.velocity_cmd)
    np.testing.assert_array_equal(win.tether_length, full.tether_length)
    rows = np.take_along_axis(full.forbidden, win.heading_index[:, :, None], axis=1)
    np.testing.assert_array_equal(win.forbidden, rows)


# ------------------------------------------------------- transformations and dtypes
def _outputs_close(a, b, atol):
    for x, y in zip(
        jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True
    ):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_allclose(x, y, rtol=0, atol=atol)


@pytest.mark.slow
def test_jit_vs_no_jit(batch, scenario):
    obs, memory = scenario.make_state(batch)
    config = Config()
    for i in (0, N_RANDOM + 2):  # a random state and the emergency state
        o, m = jax.tree_util.tree_map(lambda x, i=i: x[i], (obs, memory))
        jitted = plan_step(config, PARAMS, o, m, DT)
        with jax.disable_jit():
            eager = plan_step(config, PARAMS, o, m, DT)
        _outputs_close(jitted, eager, 1e-12)


def test_vmap_vs_python_loop(batch, scenario):
    states = batch
    out, mem = run_batch(Config(), PARAMS, states, scenario)
    obs, memory = scenario.make_state(states)
    for i in list(range(6)) + [N_RANDOM, N_RANDOM + 1, N_RANDOM + 2, N_RANDOM + 3]:
        o, m = jax.tree_util.tree_map(lambda x, i=i: x[i], (obs, memory))
        single = plan_step(Config(), PARAMS, o, m, DT)
        batch_i = jax.tree_util.tree_map(lambda x, i=i: x[i], (out, mem))
        _outputs_close(single, batch_i, 1e-12)


def test_float32_matches_float64_decisions(batch, scenario):
    """Same decisions in float32 on states where nothing is within round-off of a
    threshold (VO margin, release threshold, risk distance).
    """
    config = Config()
    states = batch
    out64, _ = run_batch(config, PARAMS, states, scenario)
    with jax.enable_x64(False):
        params32 = Params.create(dtype=jnp.float32)
        out32, _ = run_batch(config, params32, states, scenario, jnp.float32)
    assert out32.velocity_cmd.dtype == np.float32
    # Float64 margins (kernels, float64) to find the borderline candidates.
    worst = _clearance_grid(config, PARAMS, states, scenario, out64)
    border = np.abs(worst - config.vo_margin) < 0.02
    np.testing.assert_array_equal(out32.forbidden[~border], out64.forbidden[~border])
    p = pdict(PARAMS)
    d_uh = np.linalg.norm(states["hrov_position"] - states["usv_position"], axis=1)
    robust = (
        np.abs(d_uh - p["release_threshold"] * states["tether_length"]) > 1e-3
    ) & ~border.any(axis=(1, 2))
    centre = np.linalg.norm(
        states["usv_position"][:, None, :2] - states["obs_position"][..., :2], axis=-1
    )
    robust &= np.all(np.abs(centre - p["risk_distance"]) > 1e-3, axis=1)
    assert robust.sum() >= 10, robust.sum()
    r = robust
    np.testing.assert_array_equal(out32.mode[r], out64.mode[r])
    np.testing.assert_array_equal(out32.release[r], out64.release[r])
    np.testing.assert_array_equal(out32.in_risk[r], out64.in_risk[r])
    np.testing.assert_allclose(
        out32.tether_length[r], out64.tether_length[r], atol=1e-4
    )
    np.testing.assert_allclose(out32.r_disc[r], out64.r_disc[r], rtol=1e-5)
    np.testing.assert_allclose(out32.velocity_cmd[r], out64.velocity_cmd[r], atol=1e-4)


@functools.lru_cache
def _clearance_fn(config):
    def one(params, obs, out):
        from ttavo_jax.planners.tta_vo.vo import (
            obstacle_frames,
            risk_set,
            velocity_clearance,
        )

        r0, a, b, sd0 = obstacle_frames(obs.obstacles, obs.usv_position[:2])
        in_risk = risk_set(
            config, params, obs.obstacles, obs.usv_position[:2], sd0, out.r_disc
        )
        _, heading_nom, _ = guidance.los_nominal(
            obs.usv_position, obs.hrov_position, obs.route_direction, params
        )
        _, _, vel = vo.candidate_grid(config, params, heading_nom)
        clr = velocity_clearance(
            config, params, obs.obstacles, r0, a, b, sd0, out.r_disc, vel
        )
        return jnp.min(jnp.where(in_risk, clr, jnp.inf), axis=-1)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))


def _clearance_grid(config, params, states, scenario, out):
    obs, _ = scenario.make_state(states)
    return np.asarray(_clearance_fn(config)(params, obs, out))


def test_gradients_wrt_params_are_finite(batch, scenario):
    """jax.grad of Σv_cmd + ψ_cmd + u_cmd + L_tet + Σr_disc w.r.t. every Params leaf."""
    config = Config()
    states = batch
    obs, memory = scenario.make_state(states)

    def objective(params, o, m):
        out, _ = plan_step(config, params, o, m, DT)
        return (
            jnp.sum(out.velocity_cmd)
            + out.heading_cmd
            + out.speed_cmd
            + out.tether_length
            + jnp.sum(out.r_disc)
        )

    grads = jax.jit(jax.vmap(jax.grad(objective), in_axes=(None, 0, 0)))(
        PARAMS, obs, memory
    )
    for name, g in zip(PARAMS.to_dict(), jax.tree_util.tree_leaves(grads), strict=True):
        assert np.all(np.isfinite(np.asarray(g))), name
    # The gradients are meaningful: Σ r_disc = Σ max(ρ + δ_samp, r_safe), so
    # ∂/∂δ_samp + ∂/∂r_safe = N per state; v_nom depends on u0 in mode 0.
    n_obs = states["obs_length"].shape[1]
    total = np.asarray(grads.sampling_margin) + np.asarray(grads.usv_safety_radius)
    np.testing.assert_allclose(total, n_obs, atol=1e-12)
    assert np.any(np.asarray(grads.cruise_speed) != 0)


# ------------------------------------------- heading window and command heading
def test_heading_window_vs_brute_force(rng):
    """planner.heading_window (hard and soft planner) vs |wrap(ψ − ψ_prev)| ≤ Δψ_max."""
    sized = Config(window_headings=window_size(PARAMS))
    step_max = float(PARAMS.heading_step_max)
    for _ in range(100):
        nom, prev = rng.uniform(-np.pi, np.pi, 2)
        headings = vo.candidate_headings(Config(), PARAMS, jnp.asarray(nom))
        h = np.asarray(headings)
        want = np.abs((h - prev + np.pi) % (2 * np.pi) - np.pi) <= step_max
        index, adm, over = heading_window(Config(), PARAMS, headings, prev)
        np.testing.assert_array_equal(np.asarray(index), np.arange(h.shape[0]))
        np.testing.assert_array_equal(np.asarray(adm), want)
        assert not bool(over)
        index, adm, over = (
            np.asarray(x) for x in heading_window(sized, PARAMS, headings, prev)
        )
        assert index.shape == (sized.window_headings,) and not over
        np.testing.assert_array_equal(np.diff(index), 1)  # consecutive fan positions
        assert set(np.flatnonzero(want)) <= set(index.tolist())
        np.testing.assert_array_equal(adm, want[index])
    # A window smaller than the admissible set reports the overflow.
    headings = vo.candidate_headings(Config(), PARAMS, jnp.asarray(0.0))
    _, _, over = heading_window(Config(window_headings=2), PARAMS, headings, 0.0)
    assert bool(over)


def test_command_heading_keeps_the_previous_heading_at_rest():
    """planner.command_heading: atan2, ψ_prev for a zero command, finite gradient."""
    v = jnp.asarray([-1.0, 2.0])
    assert float(command_heading(v, 0.3)) == float(jnp.arctan2(2.0, -1.0))
    assert float(command_heading(jnp.zeros(2), 0.3)) == 0.3
    g = jax.grad(lambda x: command_heading(x, jnp.asarray(0.3)))(jnp.zeros(2))
    assert np.all(np.isfinite(np.asarray(g)))
