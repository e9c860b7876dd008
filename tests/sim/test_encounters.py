"""Encounter generator: COLREGs geometry, CPA placement, determinism, key mapping."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.sim import encounters
from ttavo_jax.sim.build import noise_key_data
from ttavo_jax.sim.encounters import (
    ENCOUNTER_TYPES,
    EncounterSpec,
    generate,
    generate_batch,
    noise_key_from_seed,
    scenario_key,
)
from ttavo_jax.sim.export import take

DURATION, DT = 120.0, 0.1
STRAIGHT = EncounterSpec(vessels=(1, 4))


@pytest.fixture(scope="module")
def straight64():
    """200 scenarios on a straight route, float64."""
    return generate_batch(STRAIGHT, 11, np.arange(200), DURATION, DT, jnp.float64)


def test_counts_masks_and_padding(straight64):
    scen, info = straight64
    n = np.asarray(info.n_vessels)
    assert n.min() >= 1 and n.max() <= 4 and len(set(n)) == 4
    active = np.asarray(scen.obstacles.active)
    np.testing.assert_array_equal(active, np.arange(4)[None] < n[:, None])
    vt = np.asarray(info.vessel_type)
    assert np.all((vt >= 0) == active) and set(vt[active]) == set(range(5))
    # Inactive slots are padded exactly as the scenario-file builder pads them.
    pos = np.asarray(scen.obstacles.position)
    np.testing.assert_array_equal(pos[~active], [[1e6, 1e6, 0.0]] * (~active).sum())
    assert np.all(np.asarray(scen.obstacles.length)[~active] == 1.0)
    assert np.all(np.asarray(scen.obstacles.velocity)[~active] == 0.0)


def test_dimensions_and_speeds_in_range(straight64):
    _, info = straight64
    vt = np.asarray(info.vessel_type)
    act = vt >= 0
    length, beam = np.asarray(info.length)[act], np.asarray(info.beam)[act]
    draft = np.asarray(info.draft)[act]
    assert np.all((4.0 <= length) & (length <= 30.0))
    assert np.all((2.5 <= length / beam + 1e-9) & (length / beam <= 4.0 + 1e-9))
    assert np.all((0.5 <= draft) & (draft <= 3.0))
    speed = np.asarray(info.speed)
    rel = np.asarray(info.course_rel_deg)
    ranges = {
        "head-on": STRAIGHT.speed_head_on,
        "crossing-starboard": STRAIGHT.speed_crossing,
        "crossing-port": STRAIGHT.speed_crossing,
        "overtaking": STRAIGHT.speed_overtaking,
        "overtaken": STRAIGHT.speed_overtaken,
    }
    for t, (lo, hi) in ranges.items():
        m = vt == ENCOUNTER_TYPES.index(t)
        assert m.any()
        assert np.all((lo <= speed[m]) & (speed[m] <= hi)), t
        r = rel[m]
        if t == "head-on":
            assert np.all(np.abs(r - 180.0) <= 10.0 + 1e-9)
        elif t == "crossing-starboard":
            assert np.all((45.0 <= r) & (r <= 135.0))
        elif t == "crossing-port":
            assert np.all((-135.0 <= r) & (r <= -45.0))
        else:
            assert np.all(np.abs(r) <= 10.0 + 1e-9)


def test_colregs_geometry(straight64):
    """Types seen from the pair moving along +x at 1.2 m/s."""
    scen, info = straight64
    vt = np.asarray(info.vessel_type)
    v = np.asarray(scen.obstacles.velocity)
    t_cpa = np.asarray(info.cpa_time)
    p0 = np.asarray(scen.obstacles.position)[..., :2]
    for t in ENCOUNTER_TYPES:
        m = vt == ENCOUNTER_TYPES.index(t)
        vx, vy = v[m][:, 0], v[m][:, 1]
        if t == "head-on":
            assert np.all(vx < 0)
        if t == "crossing-starboard":  # moves from starboard (−y) to port (+y)
            assert np.all(vy > 0)
        if t == "crossing-port":
            assert np.all(vy < 0)
        if t == "overtaking":  # slower than the pair, starts ahead of it
            assert np.all(vx < 1.2) and np.all(p0[m][:, 0] > 0)
        if t == "overtaken":  # faster, starts behind
            assert np.all(vx > 1.2) and np.all(p0[m][:, 0] < 0)
        assert np.all(t_cpa[m] >= 30.0 - 1e-9)


def test_cpa_placement_is_exact_on_a_straight_route(straight64):
    """The vessel passes |miss| from the nominal HROV track, closest at t_cpa."""
    scen, info = straight64
    act = np.asarray(info.vessel_type) >= 0
    p0 = np.asarray(scen.obstacles.position)[..., :2][act]
    v = np.asarray(scen.obstacles.velocity)[act]
    miss = np.asarray(info.miss_distance)[act]
    t_cpa = np.asarray(info.cpa_time)[act]
    v_nom = np.array([1.2, 0.0])
    w = v - v_nom  # p_rel(t) = p0 + t w (the nominal track starts at the origin)
    t_star = -np.sum(p0 * w, -1) / np.sum(w * w, -1)
    d_star = np.linalg.norm(p0 + t_star[:, None] * w, axis=-1)
    np.testing.assert_allclose(t_star, t_cpa, atol=1e-6)
    np.testing.assert_allclose(d_star, np.abs(miss), atol=1e-6)
    # Sign convention: miss > 0 means the vessel is on the pair's port side (+y).
    p_cpa = p0 + t_cpa[:, None] * w
    side = np.sign(p_cpa[:, 1])
    big = np.abs(miss) > 1e-3
    np.testing.assert_array_equal(side[big], np.sign(miss[big]))
    # Initial distance at least start_distance + √3 L/2.
    length = np.asarray(info.length)[act]
    clear = STRAIGHT.start_distance + math.sqrt(3) * length / 2
    assert np.all(np.linalg.norm(p0, axis=-1) >= clear - 1e-6)


@pytest.mark.slow  # 12–22 s on the shared 2-core machine
def test_route_turns_and_cpa_on_the_turned_leg():
    spec = EncounterSpec(route_turns=(2, 2), leg_length=(50.0, 50.0), vessels=(1, 1))
    scen, info = generate_batch(spec, 3, np.arange(50), DURATION, DT, jnp.float64)
    assert np.all(np.asarray(scen.route_count) == 4)
    assert np.all(np.asarray(info.route_turns) == 2)
    route = np.asarray(scen.route)
    legs = np.linalg.norm(np.diff(route, axis=1), axis=-1)
    np.testing.assert_allclose(legs[:, :2], 50.0)
    assert np.all(legs[:, 2] >= 1.2 * DURATION)
    # At t_cpa the vessel is |miss| from the HROV's planned position.
    for j in range(50):
        t = float(info.cpa_time[j, 0])
        s = 1.2 * t
        cum = np.concatenate([[0.0], np.cumsum(legs[j])])
        k = min(np.searchsorted(cum, s, "right") - 1, 2)
        d = (route[j, k + 1] - route[j, k]) / legs[j, k]
        p_nom = route[j, k] + (s - cum[k]) * d
        p_obs = (
            np.asarray(scen.obstacles.position)[j, 0, :2]
            + t * np.asarray(scen.obstacles.velocity)[j, 0]
        )
        np.testing.assert_allclose(
            np.linalg.norm(p_obs - p_nom),
            abs(float(info.miss_distance[j, 0])),
            atol=1e-6,
        )


@pytest.mark.slow  # 19–34 s on the shared 2-core machine
def test_scenario_independent_of_batch_and_jit():
    spec = EncounterSpec(route_turns=(0, 2), current_speed=(0.0, 0.3))
    full = generate_batch(spec, 5, np.arange(12), DURATION, DT, jnp.float32)
    one = generate_batch(spec, 5, [9], DURATION, DT, jnp.float32)
    for a, b in zip(
        jax.tree.leaves(take(full, 9)), jax.tree.leaves(take(one, 0)), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    # One scenario, jitted without vmap: the same draws (round-off aside).
    single = jax.jit(lambda key: generate(spec, key, DURATION, DT, jnp.float32))
    got = jax.device_get(single(scenario_key(5, 9)))
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(take(full, 9)), strict=True):
        np.testing.assert_allclose(
            np.asarray(a, float), np.asarray(b, float), rtol=1e-5, atol=1e-4
        )


def test_single_type_and_seed_changes_everything():
    spec = EncounterSpec(encounter=("overtaking",), vessels=(2, 2))
    _, info = generate_batch(spec, 0, np.arange(20), DURATION, DT)
    assert np.all(np.asarray(info.vessel_type) == ENCOUNTER_TYPES.index("overtaking"))
    _, other = generate_batch(spec, 1, np.arange(20), DURATION, DT)
    assert not np.array_equal(np.asarray(info.length), np.asarray(other.length))


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**32 - 1])
def test_noise_key_mapping_matches_the_scenario_files(seed):
    np.testing.assert_array_equal(
        np.asarray(noise_key_from_seed(np.uint32(seed))), noise_key_data(seed)
    )
    np.testing.assert_array_equal(
        noise_key_data(seed), np.asarray(jax.random.key_data(jax.random.PRNGKey(seed)))
    )


def test_type_names():
    assert encounters.type_names(np.array([0, 4, -1])) == ["head-on", "overtaken", ""]


def test_invalid_specs():
    with pytest.raises(ValueError):
        EncounterSpec(encounter=("sideways",))
    with pytest.raises(ValueError):
        EncounterSpec(vessels=(0, 2))
    with pytest.raises(ValueError):
        EncounterSpec(route_turns=(2, 1))
