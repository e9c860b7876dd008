"""Scenario files (docs/files.md): load, validate, write; the built-in scenarios."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import jax
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenario_data import mutate

from ttavo_jax.config.kit import MAX_STEPS, ConfigError
from ttavo_jax.config.scenario import (
    builtin_scenarios,
    dumps_scenario,
    load_builtin,
    load_scenario,
    paper_scenario,
    parse_scenario,
)
from ttavo_jax.config.scenario_arg import load_scenario_arg
from ttavo_jax.io.scenario import write_scenario
from ttavo_jax.sim.build import build

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "sweeps" / "scenarios").glob("*.toml"))


@pytest.fixture(scope="module", autouse=True)
def float64():
    """Float64 tolerances below; independent of tests/conftest.py's global x64."""
    with jax.enable_x64(True):
        yield


def test_paper_scenario_matches_shipped_files():
    spec = paper_scenario()
    assert spec == load_scenario(ROOT / "sweeps" / "scenarios" / "paper.toml")
    packaged = resources.files("ttavo_jax.config") / "defaults" / "paper.toml"
    assert spec == parse_scenario(tomllib.loads(packaged.read_text()), "paper.toml")
    assert spec.n_steps == 2500 and spec.dt == 0.1 and spec.duration == 250.0
    assert [o.length for o in spec.obstacles] == [12.0, 4.0, 4.5]
    assert [o.heading_deg for o in spec.obstacles] == [180.0, 90.0, 0.0]
    assert spec.params == {}  # the §4 defaults are the paper's values
    assert "paper" in builtin_scenarios() and load_builtin("paper") == spec
    with pytest.raises(ConfigError, match=r"^builtin:nope: \(file\): no such"):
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
    (dict(scenario__duration=1e9), "scenario.duration", "more than the limit"),
    (dict(scenario__duration=1e300, scenario__dt=1e-300), "scenario.duration",
     "more than the limit"),
    (dict(scenario__duration=10**400), "scenario.duration", "finite"),
    (dict(params={"heading_samples": 10**12}), "params.heading_samples", "≤"),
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
    with pytest.raises(ConfigError) as info:
        parse_scenario(mutate(**edits), "bad.toml")
    err = info.value
    assert err.file == "bad.toml" and err.key == key
    assert fragment in err.message
    assert str(err) == f"bad.toml: {key}: {err.message}"
    assert "\n" not in str(err)


def test_too_many_obstacles():
    data = mutate()
    data["obstacle"] = data["obstacle"] * 9
    with pytest.raises(ConfigError, match=r"bad.toml: obstacle: 9 obstacles exceed"):
        parse_scenario(data, "bad.toml")
    assert len(parse_scenario(data, max_obstacles=9).obstacles) == 9


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"missing.toml: \(file\): file not found"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "syntax.toml"
    bad.write_text("[scenario]\nduration = = 3\n")
    with pytest.raises(ConfigError, match=r"syntax.toml: \(toml syntax\): .*line 2"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match=r"\(file\): is a directory"):
        load_scenario(tmp_path)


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


def test_builtin_scenarios_list_only_scenarios():
    names = builtin_scenarios()
    assert names == sorted(names) and "paper" in names
    assert "sweep" not in names and "tune" not in names  # defaults, not scenarios
    assert load_scenario_arg("builtin:paper") == paper_scenario()
    path = ROOT / "sweeps" / "scenarios" / "paper.toml"
    assert load_scenario_arg(path) == load_scenario(path)
    with pytest.raises(ConfigError, match=r"^builtin:x: \(file\): .*have: paper"):
        load_scenario_arg("builtin:x")


def test_paper_scenario_planner_is_checked():
    assert paper_scenario("basic-vo").planner == "basic-vo"
    with pytest.raises(ConfigError, match=r"^paper_scenario: planner: unknown planner"):
        paper_scenario("vo")


def test_longest_run_accepted():
    dt = 0.5
    spec = parse_scenario(mutate(scenario__duration=MAX_STEPS * dt, scenario__dt=dt))
    assert spec.n_steps == MAX_STEPS
    with pytest.raises(ConfigError, match="more than the limit of 10,000,000"):
        parse_scenario(mutate(scenario__duration=(MAX_STEPS + 1) * dt, scenario__dt=dt))
