"""Scenario files (SPEC §7): load, validate, write, build the traced inputs."""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ttavo_jax.scenarios import (
    ALL_PARAM_KEYS,
    ScenarioError,
    apply_overrides,
    build,
    builtin_scenarios,
    dumps_scenario,
    load_builtin,
    load_params_file,
    load_scenario,
    noise_key_data,
    paper_scenario,
    parse_assignment,
    parse_scenario,
    write_scenario,
)
from ttavo_jax.core.types import PARAM_KEYS, STATIC_KEYS, Params

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "sweeps" / "scenarios").glob("*.toml"))


@pytest.fixture(scope="module", autouse=True)
def float64():
    """Float64 tolerances below; independent of tests/conftest.py's global x64."""
    with jax.enable_x64(True):
        yield


BASE = {
    "scenario": {"duration": 30.0, "dt": 0.1},
    "usv": {"position": [0.0, 0.0, 0.0]},
    "hrov": {"position": [0.0, 0.0, -15.0], "route": [[0.0, 0.0], [100.0, 0.0]],
             "speed": 1.2},
    "obstacle": [
        {"length": 6.0, "beam": 3.0, "draft": 1.5, "speed": 0.6, "heading_deg": 180.0,
         "position": [40.0, 0.0, 0.0]}
    ],
}  # fmt: skip


def mutate(**paths) -> dict:
    """BASE with dotted-path edits; a value of ``...`` deletes the key."""
    data = copy.deepcopy(BASE)
    for path, value in paths.items():
        *parents, leaf = path.split("__")
        node = data
        for p in parents:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        if value is ...:
            del node[leaf]
        else:
            node[leaf] = value
    return data


def test_paper_scenario_matches_shipped_files():
    spec = paper_scenario()
    assert spec == load_scenario(ROOT / "sweeps" / "scenarios" / "paper.toml")
    packaged = resources.files("ttavo_jax") / "data" / "paper.toml"
    assert spec == parse_scenario(tomllib.loads(packaged.read_text()), "paper.toml")
    assert spec.n_steps == 2500 and spec.dt == 0.1 and spec.duration == 250.0
    assert [o.length for o in spec.obstacles] == [12.0, 4.0, 4.5]
    assert [o.heading_deg for o in spec.obstacles] == [180.0, 90.0, 0.0]
    assert spec.params == {}  # the SPEC §4 defaults are the paper's values
    assert "paper" in builtin_scenarios() and load_builtin("paper") == spec
    with pytest.raises(ScenarioError, match=r"^builtin:nope: \(file\): no such"):
        load_builtin("nope")


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_examples_load_build_and_round_trip(path, tmp_path):
    spec = load_scenario(path)
    sim = build(spec)
    assert sim.n_steps == round(spec.duration / spec.dt)
    assert sim.scenario.obstacles.active.shape == (8,)
    out = tmp_path / path.name
    write_scenario(spec, out)
    assert load_scenario(out) == spec


def test_round_trip_with_every_optional_key(tmp_path):
    spec = parse_scenario(
        mutate(
            planner="planar-vo",
            scenario__current=[0.1, -0.2],
            usv__model="first-order",
            usv__surge_time_constant=3.0,
            usv__heading_time_constant=2.5,
            usv__yaw_rate_max=0.2,
            noise={"position_std": 0.3, "velocity_std": 0.01, "seed": [5, 4294967295]},
            params={"horizon": 7.25, "heading_samples": 60, "heading_side": "both",
                    "recovery_guard": True, "weight_speed": 0.1 + 0.2},
        )
    )  # fmt: skip
    text = dumps_scenario(spec)
    assert parse_scenario(tomllib.loads(text)) == spec
    assert spec.params["weight_speed"] == 0.1 + 0.2  # repr round-trips exactly
    write_scenario(spec, tmp_path / "s.toml")
    assert load_scenario(tmp_path / "s.toml") == spec


def test_build_pads_obstacles_and_route():
    data = mutate(
        hrov__route=[[0.0, 0.0], [30.0, 0.0], [30.0, 50.0]],
        params={"horizon": 6.0, "depth_layers": 4, "emergency": "max-clearance"},
        planner="basic-vo",
    )
    data["obstacle"].append(dict(data["obstacle"][0], position=[10.0, 20.0, 0.0]))
    sim = build(parse_scenario(data), max_obstacles=5, max_waypoints=6)
    obs = sim.scenario.obstacles
    np.testing.assert_array_equal(obs.active, [True, True, False, False, False])
    assert obs.position.shape == (5, 3)
    np.testing.assert_allclose(obs.velocity[0], [-0.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(obs.heading[0], math.pi)
    np.testing.assert_allclose(sim.scenario.route[3:], [[30.0, 50.0]] * 3)
    assert int(sim.scenario.route_count) == 3
    assert sim.n_obstacles == 2 and sim.n_steps == 300 and sim.model == "kinematic"
    assert sim.config.planner == "basic-vo"
    assert sim.config.depth_layers == 4 and sim.config.emergency == "max-clearance"
    assert float(sim.params.horizon) == 6.0
    assert float(sim.params.release_threshold) == 0.9  # default kept
    assert sim.params.horizon.dtype == jnp.float64  # the tests run under x64
    # one waypoint: the HROV stays put, the route is padded to two slots
    one = build(parse_scenario(mutate(hrov__route=[[0.0, 0.0]], hrov__speed=0.0)))
    assert one.scenario.route.shape == (2, 2)


def test_noise_seed_is_a_jax_key():
    for seed in (0, 7, 2**32 - 1):
        expected = jax.random.key_data(jax.random.PRNGKey(seed))
        np.testing.assert_array_equal(noise_key_data(seed), expected)
    np.testing.assert_array_equal(noise_key_data((3, 9)), [3, 9])


def test_params_keys_are_spec_keys():
    assert set(ALL_PARAM_KEYS) == set(PARAM_KEYS) | set(STATIC_KEYS)
    spec = parse_scenario(mutate(params={"release_threshold": 0.8}))
    resolved = spec.resolved_params()
    assert set(resolved) == set(ALL_PARAM_KEYS)
    assert resolved["release_threshold"] == 0.8
    assert resolved["horizon"] == float(Params.horizon)


MALFORMED = [
    (dict(scenario__dt=...), "scenario.dt", "missing"),
    (dict(usv__colour="red"), "usv.colour", "unknown key"),
    (dict(scenario__duration=True), "scenario.duration", "boolean"),
    (dict(hrov__speed="fast"), "hrov.speed", "string"),
    (dict(obstacle__0__length=float("nan")), "obstacle[0].length", "finite"),
    (dict(scenario__dt=float("inf")), "scenario.dt", "finite"),
    (dict(obstacle__0__beam=-3.0), "obstacle[0].beam", "> 0"),
    (dict(obstacle__0__draft=0.0), "obstacle[0].draft", "> 0"),
    (dict(scenario__dt=0.0), "scenario.dt", "> 0"),
    (dict(scenario__duration=0.01), "scenario.duration", "shorter than dt"),
    (dict(params={"tether_length_nominal": 10.0}), "params.tether_length_nominal",
     "HROV depth"),
    (dict(hrov__route=[]), "hrov.route", "at least one"),
    (dict(hrov__route=[[0.0, 0.0], [1.0, 2.0, 3.0]]), "hrov.route[1]", "pair"),
    (dict(usv__position=[0.0, 0.0]), "usv.position", "triple"),
    (dict(planner="vo"), "planner", "one of"),
    (dict(usv__model="dynamic"), "usv.model", "one of"),
    (dict(params={"release_threshold": 1.5}), "params.release_threshold", "(0, 1]"),
    (dict(params={"release_threshold": 0.0}), "params.release_threshold", "> 0"),
    (dict(params={"speed_min": 1.5}), "params.speed_min", "speed_max"),
    (dict(params={"horizon": 0.0}), "params.horizon", "> 0"),
    (dict(params={"weight_tracking": -1.0}), "params.weight_tracking", "≥ 0"),
    (dict(params={"depth_layers": 1}), "params.depth_layers", "≥ 2"),
    (dict(params={"heading_samples": 150.0}), "params.heading_samples", "integer"),
    (dict(params={"recovery_guard": 1}), "params.recovery_guard", "boolean"),
    (dict(params={"heading_side": "port"}), "params.heading_side", "one of"),
    (dict(params={"L0": 22.5}), "params.L0", "unknown parameter"),
    (dict(params={"tether_length_max": 20.0}), "params.tether_length_max", "≥"),
    (dict(hrov__route=[[5.0, 0.0], [100.0, 0.0]]), "hrov.route[0]", "start"),
    (dict(hrov__position=[0.0, 0.0, 3.0]), "hrov.position[2]", "surface"),
    (dict(obstacle={"length": 1.0}), "obstacle", "array of tables"),
    (dict(noise={"seed": -1}), "noise.seed", "≥ 0"),
    (dict(noise={"sigma": 1.0}), "noise.sigma", "unknown key"),
    (dict(usv__surge_time_constant=0.0), "usv.surge_time_constant", "> 0"),
    (dict(scenario__current=[0.0, "x"]), "scenario.current[1]", "number"),
    (dict(hrov=...), "hrov", "missing"),
    (dict(extra={"a": 1}), "extra", "unknown key"),
]  # fmt: skip


@pytest.mark.parametrize(
    "edits,key,fragment", MALFORMED, ids=[m[1] + ":" + m[2] for m in MALFORMED]
)
def test_malformed_scenarios_name_file_and_key(edits, key, fragment):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(mutate(**edits), "bad.toml")
    err = info.value
    assert err.file == "bad.toml" and err.key == key
    assert fragment in err.message
    assert str(err) == f"bad.toml: {key}: {err.message}"
    assert "\n" not in str(err)


def test_too_many_obstacles():
    data = mutate()
    data["obstacle"] = data["obstacle"] * 9
    with pytest.raises(ScenarioError, match=r"bad.toml: obstacle: 9 obstacles exceed"):
        parse_scenario(data, "bad.toml")
    assert len(parse_scenario(data, max_obstacles=9).obstacles) == 9


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match=r"missing.toml: \(file\): file not found"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "syntax.toml"
    bad.write_text("[scenario]\nduration = = 3\n")
    with pytest.raises(ScenarioError, match=r"syntax.toml: \(toml syntax\): .*line 2"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"\(file\): is a directory"):
        load_scenario(tmp_path)


def test_params_file_and_assignments(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[params]\nhorizon = 6\nheading_side = 'both'\n[meta]\nnote = 'x'\n")
    assert load_params_file(f) == {"horizon": 6.0, "heading_side": "both"}
    f.write_text("[params]\nhorizon = -6\n")
    with pytest.raises(ScenarioError, match=r"p.toml: params.horizon: must be > 0"):
        load_params_file(f)
    f.write_text("horizon = 6\n")
    with pytest.raises(ScenarioError, match=r"p.toml: params: missing"):
        load_params_file(f)

    assert parse_assignment("horizon=7") == ("horizon", 7)
    assert parse_assignment("heading_side=both") == ("heading_side", "both")
    assert parse_assignment("heading_side='both'") == ("heading_side", "both")
    assert parse_assignment("recovery_guard=true") == ("recovery_guard", True)
    with pytest.raises(ScenarioError, match=r"--set: horizon: cannot parse"):
        parse_assignment("horizon=1..2")
    with pytest.raises(ScenarioError, match=r"NAME=VALUE"):
        parse_assignment("horizon")

    spec = parse_scenario(mutate(params={"horizon": 5.0, "risk_distance": 20.0}))
    out = apply_overrides(
        spec,
        "s.toml",
        [("p.toml", {"horizon": 6.0, "speed_max": 1.0}), ("--set", {"horizon": 7.0})],
        planner="planar-vo",
    )
    assert out.params == {"horizon": 7.0, "risk_distance": 20.0, "speed_max": 1.0}
    assert out.planner == "planar-vo"
    with pytest.raises(ScenarioError, match=r"^--set: horizon: must be > 0"):
        apply_overrides(spec, "s.toml", [("--set", {"horizon": -1})])
    with pytest.raises(ScenarioError, match=r"^--set: speed_min: .* > speed_max"):
        apply_overrides(spec, "s.toml", [("--set", {"speed_min": 2})])
    with pytest.raises(ScenarioError, match=r"^--set: nope: unknown parameter"):
        apply_overrides(spec, "s.toml", [("--set", {"nope": 1})])
    with pytest.raises(ScenarioError, match=r"^--set: tether_length_nominal: .*depth"):
        apply_overrides(spec, "s.toml", [("--set", {"tether_length_nominal": 12})])


@given(
    horizon=st.floats(1e-3, 1e3, allow_nan=False),
    heading=st.floats(-720.0, 720.0, allow_nan=False),
    position=st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=3, max_size=3),
    route=st.lists(
        st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=2, max_size=2),
        max_size=4,
    ),
    seed=st.integers(0, 2**63 - 1),
)
@settings(max_examples=60)
def test_dumps_round_trips_exactly(horizon, heading, position, route, seed):
    data = mutate(
        params={"horizon": horizon},
        obstacle__0__heading_deg=heading,
        obstacle__0__position=position,
        hrov__route=[[0.0, 0.0], *route],
        noise={"seed": seed},
    )
    spec = parse_scenario(data)
    assert parse_scenario(tomllib.loads(dumps_scenario(spec))) == spec
