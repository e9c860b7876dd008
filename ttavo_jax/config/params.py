"""The docs/method.md §4 parameters: value rules, ``--params`` files and overrides.

:func:`check_param` validates one parameter on its own, :func:`check_params` the
rules between parameters (speed range, tether lengths against the start geometry).
A parameter file holds a ``[params]`` table (:func:`load_params_file`); ``--set
NAME=VALUE`` assignments are parsed by :func:`parse_assignment`; both are applied to
a scenario by :func:`apply_overrides` (docs/files.md).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from typing import Any

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.planner_ref import planner_param, planner_reference
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.core.types import (
    EMERGENCIES,
    HEADING_SIDES,
    MODELS,
    RISK_SCREENINGS,
    TETHER_CONSTRAINTS,
)
from ttavo_jax.sim.spec import PARAM_DEFAULTS, STATIC_DEFAULTS, ScenarioSpec

# Value rules for the traced parameters: (lower bound, lower bound inclusive).
PARAM_LOWER = {
    "tether_length_nominal": (0.0, False),
    "tether_length_max": (0.0, False),
    "release_threshold": (0.0, False),
    "release_rate": (0.0, True),
    "recovery_rate": (0.0, True),
    "horizon": (0.0, False),
    "risk_distance": (0.0, True),
    "speed_min": (0.0, True),
    "speed_max": (0.0, False),
    "heading_resolution_deg": (0.0, False),
    "sampling_margin": (0.0, True),
    "usv_safety_radius": (0.0, True),
    "fixed_domain_radius": (0.0, True),
    "cruise_speed": (0.0, True),
    "distance_gain": (0.0, True),
    "tracking_distance": (0.0, True),
    "weight_tracking": (0.0, True),
    "weight_smoothness": (0.0, True),
    "heading_step_max": (0.0, True),
    "hull_radius": (0.0, True),
    "weight_speed": (0.0, True),
    # rh-search (docs/rh_search.md)
    "replan_period": (0.0, False),
    "rh_horizon": (0.0, False),
    "rh_margin_cap": (0.0, True),
    "rh_tracking_gain": (0.0, False),
    "rh_switch_cost": (0.0, True),
}
# Static integers: minimum, and a maximum that keeps the candidate grids allocatable.
STATIC_INT_RANGE = {
    "heading_samples": (1, 100_000),
    "speed_samples": (1, 100_000),
    "depth_layers": (2, 100_000),
    "boundary_samples": (1, 100_000),
}
ALL_KEYS = ("planner", "model", "recovery_guard")  # with the tables below

STATIC_CHOICES = {
    "heading_side": HEADING_SIDES,
    "risk_screening": RISK_SCREENINGS,
    "emergency": EMERGENCIES,
    "tether_constraint": TETHER_CONSTRAINTS,
}


def is_param_key(name: str) -> bool:
    """``name`` is a docs/method.md §4 key, ``planner`` or ``model``."""
    return (
        name in ALL_KEYS
        or name in PARAM_LOWER
        or name in STATIC_INT_RANGE
        or name in STATIC_CHOICES
    )


def check_param(ctx: str, name: str, value: Any, prefix: str = "params.") -> Any:
    """Validate one docs/method.md §4 parameter on its own; returns its value.

    Args:
        ctx: file name for messages.
        name: the parameter.
        value: as TOML gives it.
        prefix: prepended to ``name`` in messages.

    Raises:
        ConfigError: unknown name, wrong type, non-finite or out-of-range value.
    """
    key = f"{prefix}{name}"
    if name in PARAM_LOWER:
        bound, inclusive = PARAM_LOWER[name]
        x = kit.at_least(ctx, key, value, bound, inclusive)
        if name == "release_threshold" and x > 1.0:
            raise ConfigError(ctx, key, f"must be in (0, 1], got {x:g}")
        return x
    if name in STATIC_INT_RANGE:
        return kit.integer(ctx, key, value, *STATIC_INT_RANGE[name])
    if name in STATIC_CHOICES:
        return kit.choice(ctx, key, value, STATIC_CHOICES[name])
    if name == "recovery_guard":
        return kit.boolean(ctx, key, value)
    raise ConfigError(ctx, key, "unknown parameter (see docs/method.md §4)")


def check_params(
    params: Mapping[str, Any],
    sources: Mapping[str, str],
    hrov_position: tuple[float, float, float],
    usv_position: tuple[float, float, float],
    prefix: str = "params.",
) -> None:
    """Cross-parameter checks on the resolved parameters (after overrides).

    Args:
        params: every §4 key (defaults included), values already validated.
        sources: file that set each key (for the error message; default: the
            scenario file under key ``""``).
        hrov_position, usv_position: initial positions (the HROV's xy at the route
            start), m.
        prefix: prepended to keys in messages.

    Raises:
        ConfigError: speed_min > speed_max, L_max < L_0, or L_0 shorter than the
            HROV depth or the initial USV–HROV distance.
    """

    def fail(key: str, message: str) -> None:
        raise ConfigError(sources.get(key, sources[""]), f"{prefix}{key}", message)

    if params["speed_min"] > params["speed_max"]:
        fail(
            "speed_min",
            f"speed_min {params['speed_min']:g} > speed_max {params['speed_max']:g}",
        )
    l0, lmax = params["tether_length_nominal"], params["tether_length_max"]
    if lmax < l0:
        fail(
            "tether_length_max",
            f"must be ≥ tether_length_nominal {l0:g}, got {lmax:g}",
        )
    depth = abs(hrov_position[2] - usv_position[2])
    if l0 < depth:
        fail(
            "tether_length_nominal",
            f"{l0:g} m is shorter than the HROV depth {depth:g} m",
        )
    gap = math.dist(hrov_position, usv_position)
    if l0 < gap:
        fail(
            "tether_length_nominal",
            f"{l0:g} m is shorter than the initial USV–HROV distance {gap:g} m",
        )


def load_params_file(path: str | os.PathLike) -> dict[str, Any]:
    """The ``[params]`` and ``[planner_params]`` tables of a parameter file.

    ``[params]`` is validated key by key; ``[planner_params]`` (a plug-in planner's
    own parameters) is checked against the planner where it is applied. The file may
    hold other tables (e.g. a tuning run's metadata); they are ignored.

    Raises:
        ConfigError: unreadable file, neither table, or a bad parameter.
    """
    data = kit.read_toml(path)
    if "params" not in data and "planner_params" not in data:
        raise ConfigError(path, "params", "missing [params] table")
    table = kit.table(str(path), "params", data.get("params", {}))
    out = {k: check_param(str(path), k, v) for k, v in table.items()}
    own = kit.table(str(path), "planner_params", data.get("planner_params", {}))
    for name, value in own.items():
        if is_param_key(name):
            raise ConfigError(
                path, f"planner_params.{name}", "a §4 parameter: put it in [params]"
            )
        out[name] = value
    return out


def parse_assignment(text: str, ctx: str = "--set") -> tuple[str, Any]:
    """``NAME=VALUE`` with VALUE parsed as a TOML scalar (bare words are strings).

    Raises:
        ConfigError: no ``=``, no name, or a value TOML cannot parse.
    """
    name, sep, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    if not sep or not name:
        raise ConfigError(ctx, text or "(empty)", "expected NAME=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw and all(c.isalnum() or c in "-_" for c in raw):
            value = raw  # bare word, e.g. heading_side=both
        else:
            raise ConfigError(ctx, name, f"cannot parse {raw!r} as a value") from None
    return name, value


def apply_overrides(
    spec: ScenarioSpec,
    scenario_file: str,
    overrides: list[tuple[str, Mapping[str, Any]]],
    planner: str | None = None,
    model: str | None = None,
) -> ScenarioSpec:
    """Apply ``[params]`` overrides in order (later wins) and re-validate.

    Args:
        spec: the scenario as loaded from ``scenario_file``.
        scenario_file: its name, for messages about keys it set.
        overrides: (source name, {key: value}) pairs, e.g. a ``--params`` file then
            ``--set``. Keys are §4 parameter names, ``planner`` or ``model``.
        planner, model: command-line choices (``None``: keep the scenario's).

    Raises:
        ConfigError: a bad value, named by the source that set it.
    """
    params = dict(spec.params)
    sources = {k: scenario_file for k in params}
    own = {
        k: (scenario_file, f"planner_params.{k}", v)
        for k, v in spec.planner_params.items()
    }
    for source, values in overrides:
        for name, value in values.items():
            if not is_param_key(name):  # a plug-in's own parameter (checked below)
                own[name] = (source, name, value)
                continue
            if name == "planner":
                spec = spec.replace(planner=planner_reference(source, name, value))
                continue
            if name == "model":
                spec = spec.replace(model=kit.choice(source, name, value, MODELS))
                continue
            params[name] = check_param(source, name, value, prefix="")
            sources[name] = source
    if planner is not None:
        spec = spec.replace(
            planner=planner_reference("command line", "--planner", planner)
        )
    if model is not None:
        spec = spec.replace(model=kit.choice("command line", "--model", model, MODELS))
    chosen = load_planner(spec.planner)
    spec = spec.replace(
        planner_params={
            k: planner_param(src, key, chosen, k, v) for k, (src, key, v) in own.items()
        }
    )
    resolved = {**PARAM_DEFAULTS, **STATIC_DEFAULTS, **params}
    src = {"": scenario_file, **sources}
    check_params(
        resolved,
        src,
        (*spec.route[0], spec.hrov_position[2]),
        spec.usv_position,
        prefix="",
    )
    return spec.replace(params=params)
