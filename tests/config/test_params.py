"""The §4 parameters: value rules, parameter files, ``--set`` and overrides."""

from __future__ import annotations

import pytest
from scenario_data import mutate

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.params import (
    apply_overrides,
    check_param,
    load_params_file,
    parse_assignment,
)
from ttavo_jax.config.scenario import parse_scenario
from ttavo_jax.core.types import PARAM_KEYS, STATIC_KEYS, Params
from ttavo_jax.sim.spec import ALL_PARAM_KEYS, PARAM_DEFAULTS, STATIC_DEFAULTS


def test_params_keys_are_spec_keys():
    assert set(ALL_PARAM_KEYS) == set(PARAM_KEYS) | set(STATIC_KEYS)
    spec = parse_scenario(mutate(params={"release_threshold": 0.8}))
    resolved = spec.resolved_params()
    assert set(resolved) == set(ALL_PARAM_KEYS)
    assert resolved["release_threshold"] == 0.8
    assert resolved["horizon"] == float(Params.horizon)


def test_params_file_and_assignments(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[params]\nhorizon = 6\nheading_side = 'both'\n[meta]\nnote = 'x'\n")
    assert load_params_file(f) == {"horizon": 6.0, "heading_side": "both"}
    f.write_text("[params]\nhorizon = -6\n")
    with pytest.raises(ConfigError, match=r"p.toml: params.horizon: must be > 0"):
        load_params_file(f)
    f.write_text("horizon = 6\n")
    with pytest.raises(ConfigError, match=r"p.toml: params: missing"):
        load_params_file(f)

    assert parse_assignment("horizon=7") == ("horizon", 7)
    assert parse_assignment("heading_side=both") == ("heading_side", "both")
    assert parse_assignment("heading_side='both'") == ("heading_side", "both")
    assert parse_assignment("recovery_guard=true") == ("recovery_guard", True)
    with pytest.raises(ConfigError, match=r"--set: horizon: cannot parse"):
        parse_assignment("horizon=1..2")
    with pytest.raises(ConfigError, match=r"NAME=VALUE"):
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
    with pytest.raises(ConfigError, match=r"^--set: horizon: must be > 0"):
        apply_overrides(spec, "s.toml", [("--set", {"horizon": -1})])
    with pytest.raises(ConfigError, match=r"^--set: speed_min: .* > speed_max"):
        apply_overrides(spec, "s.toml", [("--set", {"speed_min": 2})])
    with pytest.raises(ConfigError, match=r"^--set: nope: unknown parameter"):
        apply_overrides(spec, "s.toml", [("--set", {"nope": 1})])
    with pytest.raises(ConfigError, match=r"^--set: tether_length_nominal: .*depth"):
        apply_overrides(spec, "s.toml", [("--set", {"tether_length_nominal": 12})])


def test_every_default_passes_its_own_rule():
    for name, value in {**PARAM_DEFAULTS, **STATIC_DEFAULTS}.items():
        assert check_param("defaults", name, value) == value


def test_check_param_messages_name_file_and_key():
    with pytest.raises(ConfigError) as info:
        check_param("f.toml", "horizon", "long", prefix="grid.")
    assert str(info.value) == "f.toml: grid.horizon: expected a number, got a string"
    with pytest.raises(ConfigError, match=r"^f.toml: params.nope: unknown parameter"):
        check_param("f.toml", "nope", 1)
    with pytest.raises(ConfigError, match=r"^f.toml: params.speed_samples: must be ≤"):
        check_param("f.toml", "speed_samples", 10**9)


def test_command_line_choices_are_checked():
    spec = parse_scenario(mutate())
    with pytest.raises(ConfigError, match=r"^command line: --planner: unknown planner"):
        apply_overrides(spec, "s.toml", [], planner="vo")
    with pytest.raises(ConfigError, match=r"^command line: --model: must be one of"):
        apply_overrides(spec, "s.toml", [], model="boat")
    out = apply_overrides(spec, "s.toml", [("p.toml", {"model": "first-order"})])
    assert out.model == "first-order"
