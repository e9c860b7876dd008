"""Scenario files and trajectory files (SPEC §7), and the built-in paper scenario.

A scenario file (TOML) is read with :mod:`tomllib`, validated key by key into a
:class:`ScenarioSpec` (plain Python values), and built into the traced
:class:`~ttavo_jax.core.types.Scenario`, the :class:`~ttavo_jax.core.types.Params`, the static
:class:`~ttavo_jax.core.types.Config`, the USV model name and the step count
(:func:`build`). Every malformed file raises :class:`ScenarioError`, whose ``str`` is
one line ``<file>: <key>: <message>``.

Besides the SPEC §7 keys, these optional keys exist so that a sweep-generated encounter
can be exported and rerun exactly (see the README):

* ``[scenario] current = [cx, cy]`` m/s, a constant current added to the USV's ground
  velocity (default ``[0, 0]``);
* ``[usv] surge_time_constant`` (s, 2.0), ``heading_time_constant`` (s, 1.5),
  ``yaw_rate_max`` (rad/s, 0.3): the ``first-order`` model's lags and yaw-rate limit;
* ``[noise] position_std`` (m, 0), ``velocity_std`` (m/s, 0), ``seed`` (int ≥ 0, or the
  raw key data ``[hi, lo]`` of a ``jax.random`` key, 0): Gaussian noise on what the
  planner sees of the obstacles (the metrics always use the true state).

The trajectory file (``.npz``) holds the recorded arrays of a rollout with only the
active obstacle slots, plus JSON strings of the parameters, the configuration and the
metrics, and the scenario as TOML text (:func:`trajectory_arrays`,
:func:`save_trajectory`, :func:`load_trajectory`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import (
    EMERGENCIES,
    HEADING_SIDES,
    MODELS,
    PARAM_KEYS,
    PLANNERS,
    RISK_SCREENINGS,
    STATIC_KEYS,
    TETHER_CONSTRAINTS,
    Config,
    Obstacles,
    Params,
    Scenario,
)

DEFAULT_MAX_OBSTACLES = 8
USV_MODEL_DEFAULTS = {
    "surge_time_constant": 2.0,  # s, T_u
    "heading_time_constant": 1.5,  # s, T_ψ
    "yaw_rate_max": 0.3,  # rad/s
}
NOISE_DEFAULTS = {"position_std": 0.0, "velocity_std": 0.0, "seed": 0}
STATIC_DEFAULTS = {k: getattr(Config(), k) for k in STATIC_KEYS}
PARAM_DEFAULTS = {k: float(getattr(Params, k)) for k in PARAM_KEYS}
ALL_PARAM_KEYS = PARAM_KEYS + STATIC_KEYS

# Value rules for the traced parameters: (lower bound, lower bound inclusive).
_PARAM_LOWER = {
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
}
_STATIC_INT_MIN = {
    "heading_samples": 1,
    "speed_samples": 1,
    "depth_layers": 2,
    "boundary_samples": 1,
}
_STATIC_CHOICES = {
    "heading_side": HEADING_SIDES,
    "risk_screening": RISK_SCREENINGS,
    "emergency": EMERGENCIES,
    "tether_constraint": TETHER_CONSTRAINTS,
}


class ScenarioError(ValueError):
    """A malformed scenario, parameter file or override.

    ``str(err)`` is one line, ``<file>: <key>: <message>``.
    """

    def __init__(self, file: str | os.PathLike, key: str, message: str):
        self.file = str(file)
        self.key = key
        self.message = " ".join(str(message).split())
        super().__init__(f"{self.file}: {self.key}: {self.message}")


# --------------------------------------------------------------------------------------
# Data model of a scenario file (plain Python values, validated).


@dataclasses.dataclass(frozen=True)
class ObstacleSpec:
    """One ``[[obstacle]]``: L, B, D (m), speed (m/s), heading (deg), position (m)."""

    length: float
    beam: float
    draft: float
    speed: float
    heading_deg: float
    position: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A validated scenario file (SPEC §7 plus the optional keys of this module).

    Attributes:
        duration: s, simulated time; ``n_steps = round(duration/dt)``.
        dt: s, planning and integration period.
        usv_position: m, initial USV position (at rest).
        hrov_position: m, initial HROV position (its depth stays constant).
        route: m, HROV waypoints [x, y]; the first is the start.
        hrov_speed: m/s, along the route, then the HROV stops.
        obstacles: the ``[[obstacle]]`` tables.
        planner: ``tta-vo`` | ``planar-vo`` | ``basic-vo``.
        model: USV model, ``kinematic`` | ``first-order``.
        params: the ``[params]`` overrides (SPEC §4 keys, static ones included).
        current: m/s, constant current on the USV.
        surge_time_constant, heading_time_constant, yaw_rate_max: first-order model.
        noise_position_std, noise_velocity_std: obstacle observation noise (m, m/s).
        noise_seed: int, or raw key data (hi, lo).
    """

    duration: float
    dt: float
    usv_position: tuple[float, float, float]
    hrov_position: tuple[float, float, float]
    route: tuple[tuple[float, float], ...]
    hrov_speed: float
    obstacles: tuple[ObstacleSpec, ...] = ()
    planner: str = "tta-vo"
    model: str = "kinematic"
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    current: tuple[float, float] = (0.0, 0.0)
    surge_time_constant: float = USV_MODEL_DEFAULTS["surge_time_constant"]
    heading_time_constant: float = USV_MODEL_DEFAULTS["heading_time_constant"]
    yaw_rate_max: float = USV_MODEL_DEFAULTS["yaw_rate_max"]
    noise_position_std: float = 0.0
    noise_velocity_std: float = 0.0
    noise_seed: int | tuple[int, int] = 0

    @property
    def n_steps(self) -> int:
        """Number of planner steps K = round(duration/dt)."""
        return int(round(self.duration / self.dt))

    def resolved_params(self) -> dict[str, Any]:
        """Every SPEC §4 key (defaults overridden by ``params``)."""
        out: dict[str, Any] = {**PARAM_DEFAULTS, **STATIC_DEFAULTS}
        out.update(self.params)
        return out

    def replace(self, **changes: Any) -> ScenarioSpec:
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------
# Validation helpers. ``ctx`` is the file name used in error messages.


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _number(ctx: str, key: str, value: Any) -> float:
    """A finite real number (TOML integer or float; booleans are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(ctx, key, f"expected a number, got {_type_name(value)}")
    if not math.isfinite(value):
        raise ScenarioError(ctx, key, f"must be finite, got {value}")
    return float(value)


def _positive(ctx: str, key: str, value: Any) -> float:
    x = _number(ctx, key, value)
    if x <= 0:
        raise ScenarioError(ctx, key, f"must be > 0, got {x:g}")
    return x


def _nonnegative(ctx: str, key: str, value: Any) -> float:
    x = _number(ctx, key, value)
    if x < 0:
        raise ScenarioError(ctx, key, f"must be ≥ 0, got {x:g}")
    return x


def _integer(ctx: str, key: str, value: Any, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(ctx, key, f"expected an integer, got {_type_name(value)}")
    if minimum is not None and value < minimum:
        raise ScenarioError(ctx, key, f"must be ≥ {minimum}, got {value}")
    return int(value)


def _string(ctx: str, key: str, value: Any, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str):
        raise ScenarioError(ctx, key, f"expected a string, got {_type_name(value)}")
    if value not in choices:
        allowed = " | ".join(choices)
        raise ScenarioError(ctx, key, f"must be one of {allowed}, got {value!r}")
    return value


def _vector(ctx: str, key: str, value: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} elements" if isinstance(value, list) else _type_name(value)
        raise ScenarioError(ctx, key, f"must be {what}, got {got}")
    return tuple(_number(ctx, f"{key}[{j}]", v) for j, v in enumerate(value))


def _table(ctx: str, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(ctx, key, f"must be a table, got {_type_name(value)}")
    return value


def _check_keys(
    ctx: str,
    prefix: str,
    table: Mapping[str, Any],
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
) -> None:
    for key in table:
        if key not in required and key not in optional:
            raise ScenarioError(ctx, f"{prefix}{key}", "unknown key")
    for key in required:
        if key not in table:
            raise ScenarioError(ctx, f"{prefix}{key}", "missing required key")


def check_param(ctx: str, name: str, value: Any, prefix: str = "params.") -> Any:
    """Validate one SPEC §4 parameter on its own; returns its normalised value.

    Raises:
        ScenarioError: unknown name, wrong type, non-finite or out-of-range value.
    """
    key = f"{prefix}{name}"
    if name in _PARAM_LOWER:
        x = _number(ctx, key, value)
        bound, inclusive = _PARAM_LOWER[name]
        if x < bound or (x == bound and not inclusive):
            op = "≥" if inclusive else ">"
            raise ScenarioError(ctx, key, f"must be {op} {bound:g}, got {x:g}")
        if name == "release_threshold" and x > 1.0:
            raise ScenarioError(ctx, key, f"must be in (0, 1], got {x:g}")
        return x
    if name in _STATIC_INT_MIN:
        return _integer(ctx, key, value, _STATIC_INT_MIN[name])
    if name in _STATIC_CHOICES:
        return _string(ctx, key, value, _STATIC_CHOICES[name])
    if name == "recovery_guard":
        if not isinstance(value, bool):
            raise ScenarioError(
                ctx, key, f"expected a boolean, got {_type_name(value)}"
            )
        return value
    raise ScenarioError(ctx, key, "unknown parameter (see SPEC §4)")


def check_params(
    params: Mapping[str, Any],
    sources: Mapping[str, str],
    hrov_position: tuple[float, float, float],
    usv_position: tuple[float, float, float],
    prefix: str = "params.",
) -> None:
    """Cross-parameter checks on the resolved parameters (after overrides).

    Args:
        params: every SPEC §4 key (defaults included), values already validated.
        sources: file that set each key (for the error message; default: the
            scenario file under key ``""``).
        hrov_position, usv_position: initial positions (the HROV's xy at the route
            start), m.
    """

    def fail(key: str, message: str) -> None:
        raise ScenarioError(sources.get(key, sources[""]), f"{prefix}{key}", message)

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


# --------------------------------------------------------------------------------------
# Parsing.

_TOP_REQUIRED = ("scenario", "usv", "hrov")
_TOP_OPTIONAL = ("planner", "obstacle", "params", "noise")
_OBSTACLE_KEYS = ("length", "beam", "draft", "speed", "heading_deg", "position")


def parse_scenario(
    data: Mapping[str, Any],
    file: str | os.PathLike = "<scenario>",
    max_obstacles: int = DEFAULT_MAX_OBSTACLES,
    sources: Mapping[str, str] | None = None,
) -> ScenarioSpec:
    """Validate a scenario mapping (as ``tomllib`` returns it) into a ScenarioSpec.

    Args:
        data: the parsed TOML document.
        file: name used in error messages.
        max_obstacles: obstacle slot limit (more ``[[obstacle]]`` tables is an error).
        sources: per ``[params]`` key, the file that set it (overrides), for messages.

    Raises:
        ScenarioError: on the first problem found.
    """
    ctx = str(file)
    data = _table(ctx, "(document)", data)
    _check_keys(ctx, "", data, _TOP_REQUIRED, _TOP_OPTIONAL)

    planner = "tta-vo"
    if "planner" in data:
        planner = _string(ctx, "planner", data["planner"], PLANNERS)

    sc = _table(ctx, "scenario", data["scenario"])
    _check_keys(ctx, "scenario.", sc, ("duration", "dt"), ("current",))
    duration = _positive(ctx, "scenario.duration", sc["duration"])
    dt = _positive(ctx, "scenario.dt", sc["dt"])
    if round(duration / dt) < 1:
        raise ScenarioError(
            ctx, "scenario.duration", f"{duration:g} s is shorter than dt {dt:g} s"
        )
    current = (0.0, 0.0)
    if "current" in sc:
        current = _vector(ctx, "scenario.current", sc["current"], 2, "a pair [cx, cy]")

    usv = _table(ctx, "usv", data["usv"])
    _check_keys(ctx, "usv.", usv, ("position",), ("model", *USV_MODEL_DEFAULTS))
    usv_position = _vector(
        ctx, "usv.position", usv["position"], 3, "a triple [x, y, z]"
    )
    model = "kinematic"
    if "model" in usv:
        model = _string(ctx, "usv.model", usv["model"], MODELS)
    lags = {
        k: _positive(ctx, f"usv.{k}", usv[k]) if k in usv else v
        for k, v in USV_MODEL_DEFAULTS.items()
    }

    hrov = _table(ctx, "hrov", data["hrov"])
    _check_keys(ctx, "hrov.", hrov, ("position", "route", "speed"))
    hrov_position = _vector(
        ctx, "hrov.position", hrov["position"], 3, "a triple [x, y, z]"
    )
    if hrov_position[2] > 0:
        raise ScenarioError(
            ctx,
            "hrov.position[2]",
            f"the HROV must be at or below the surface (z ≤ 0), "
            f"got {hrov_position[2]:g}",
        )
    route_raw = hrov["route"]
    if not isinstance(route_raw, list):
        raise ScenarioError(
            ctx,
            "hrov.route",
            f"must be an array of [x, y], got {_type_name(route_raw)}",
        )
    if not route_raw:
        raise ScenarioError(ctx, "hrov.route", "must have at least one waypoint")
    route = tuple(
        _vector(ctx, f"hrov.route[{j}]", w, 2, "a pair [x, y]")
        for j, w in enumerate(route_raw)
    )
    if not np.allclose(route[0], hrov_position[:2], rtol=0.0, atol=1e-9):
        raise ScenarioError(
            ctx,
            "hrov.route[0]",
            f"the first waypoint {list(route[0])} must be the start "
            f"hrov.position[:2] = {list(hrov_position[:2])}",
        )
    hrov_speed = _nonnegative(ctx, "hrov.speed", hrov["speed"])

    obstacles: list[ObstacleSpec] = []
    if "obstacle" in data:
        raw = data["obstacle"]
        if not isinstance(raw, list) or not all(isinstance(o, dict) for o in raw):
            raise ScenarioError(
                ctx, "obstacle", "must be an array of tables ([[obstacle]])"
            )
        if len(raw) > max_obstacles:
            raise ScenarioError(
                ctx,
                "obstacle",
                f"{len(raw)} obstacles exceed the slot limit of {max_obstacles}",
            )
        for i, o in enumerate(raw):
            pre = f"obstacle[{i}]."
            _check_keys(ctx, pre, o, _OBSTACLE_KEYS)
            obstacles.append(
                ObstacleSpec(
                    length=_positive(ctx, pre + "length", o["length"]),
                    beam=_positive(ctx, pre + "beam", o["beam"]),
                    draft=_positive(ctx, pre + "draft", o["draft"]),
                    speed=_nonnegative(ctx, pre + "speed", o["speed"]),
                    heading_deg=_number(ctx, pre + "heading_deg", o["heading_deg"]),
                    position=_vector(
                        ctx, pre + "position", o["position"], 3, "a triple [x, y, z]"
                    ),
                )
            )

    noise = dict(NOISE_DEFAULTS)
    if "noise" in data:
        nz = _table(ctx, "noise", data["noise"])
        _check_keys(ctx, "noise.", nz, (), tuple(NOISE_DEFAULTS))
        for k in ("position_std", "velocity_std"):
            if k in nz:
                noise[k] = _nonnegative(ctx, f"noise.{k}", nz[k])
        if "seed" in nz:
            noise["seed"] = _seed(ctx, nz["seed"])

    params: dict[str, Any] = {}
    src = {"": ctx, **(sources or {})}
    if "params" in data:
        table = _table(ctx, "params", data["params"])
        for name, value in table.items():
            params[name] = check_param(src.get(name, ctx), name, value)
    resolved = {**PARAM_DEFAULTS, **STATIC_DEFAULTS, **params}
    check_params(resolved, src, (*route[0], hrov_position[2]), usv_position)

    return ScenarioSpec(
        duration=duration,
        dt=dt,
        usv_position=usv_position,
        hrov_position=hrov_position,
        route=route,
        hrov_speed=hrov_speed,
        obstacles=tuple(obstacles),
        planner=planner,
        model=model,
        params=params,
        current=current,
        surge_time_constant=lags["surge_time_constant"],
        heading_time_constant=lags["heading_time_constant"],
        yaw_rate_max=lags["yaw_rate_max"],
        noise_position_std=noise["position_std"],
        noise_velocity_std=noise["velocity_std"],
        noise_seed=noise["seed"],
    )


def _seed(ctx: str, value: Any) -> int | tuple[int, int]:
    if isinstance(value, list):
        if len(value) != 2:
            raise ScenarioError(
                ctx, "noise.seed", "raw key data must be a pair [hi, lo] of uint32"
            )
        pair = tuple(
            _integer(ctx, f"noise.seed[{j}]", v, 0) for j, v in enumerate(value)
        )
        if any(v >= 2**32 for v in pair):
            raise ScenarioError(ctx, "noise.seed", "raw key data must be uint32")
        return pair
    return _integer(ctx, "noise.seed", value, 0)


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file; missing file and syntax errors raise ScenarioError."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(path, "(file)", "file not found") from None
    except IsADirectoryError:
        raise ScenarioError(path, "(file)", "is a directory, not a file") from None
    except OSError as err:
        raise ScenarioError(path, "(file)", err.strerror or str(err)) from None
    except UnicodeDecodeError as err:
        raise ScenarioError(path, "(toml)", f"not UTF-8 text: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, "(toml syntax)", str(err)) from None


def load_scenario(
    path: str | os.PathLike, max_obstacles: int = DEFAULT_MAX_OBSTACLES
) -> ScenarioSpec:
    """Read and validate a scenario file (SPEC §7)."""
    return parse_scenario(read_toml(path), path, max_obstacles)


BUILTIN_PREFIX = "builtin:"


def builtin_scenarios() -> list[str]:
    """Names of the scenario files shipped in ``ttavo_jax/data`` (e.g. ``paper``)."""
    from importlib import resources

    data = resources.files("ttavo_jax.config") / "defaults"
    return sorted(p.name[:-5] for p in data.iterdir() if p.name.endswith(".toml"))


def load_builtin(name: str, max_obstacles: int = DEFAULT_MAX_OBSTACLES) -> ScenarioSpec:
    """A scenario shipped with the package, by name (``builtin:paper`` on the CLI)."""
    from importlib import resources

    label = BUILTIN_PREFIX + name
    if name not in builtin_scenarios():
        known = ", ".join(builtin_scenarios())
        raise ScenarioError(
            label, "(file)", f"no such built-in scenario (have: {known})"
        )
    text = (resources.files("ttavo_jax.config") / "defaults" / f"{name}.toml").read_text()
    return parse_scenario(tomllib.loads(text), label, max_obstacles)


def load_params_file(path: str | os.PathLike) -> dict[str, Any]:
    """The ``[params]`` table of a parameter file (validated key by key).

    The file may hold only a ``[params]`` table (other tables, e.g. a tuning run's
    metadata, are ignored as long as ``[params]`` is present).
    """
    data = read_toml(path)
    if "params" not in data:
        raise ScenarioError(path, "params", "missing [params] table")
    table = _table(str(path), "params", data["params"])
    return {k: check_param(str(path), k, v) for k, v in table.items()}


def parse_assignment(text: str, ctx: str = "--set") -> tuple[str, Any]:
    """``NAME=VALUE`` with VALUE parsed as a TOML scalar (bare words are strings)."""
    name, sep, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    if not sep or not name:
        raise ScenarioError(ctx, text or "(empty)", "expected NAME=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw and all(c.isalnum() or c in "-_" for c in raw):
            value = raw  # bare word, e.g. heading_side=both
        else:
            raise ScenarioError(ctx, name, f"cannot parse {raw!r} as a value") from None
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
        overrides: (source name, {key: value}) pairs, e.g. a ``--params`` file then
            ``--set``. Keys are SPEC §4 parameter names, or ``planner``.
        planner, model: command-line choices (validated by the caller's parser).
    """
    params = dict(spec.params)
    sources = {k: scenario_file for k in params}
    for source, values in overrides:
        for name, value in values.items():
            if name == "planner":
                spec = spec.replace(planner=_string(source, name, value, PLANNERS))
                continue
            if name == "model":
                spec = spec.replace(model=_string(source, name, value, MODELS))
                continue
            params[name] = check_param(source, name, value, prefix="")
            sources[name] = source
    if planner is not None:
        spec = spec.replace(
            planner=_string("command line", "--planner", planner, PLANNERS)
        )
    if model is not None:
        spec = spec.replace(model=_string("command line", "--model", model, MODELS))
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


# --------------------------------------------------------------------------------------
# Writing (by hand: the format is small).


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write non-finite value {value}")
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def dumps_scenario(spec: ScenarioSpec) -> str:
    """The scenario as TOML text; ``parse_scenario(tomllib.loads(...))`` inverts it."""
    lines = [f"planner = {_toml_value(spec.planner)}", "", "[scenario]"]
    lines += [
        f"duration = {_toml_value(float(spec.duration))}",
        f"dt = {_toml_value(float(spec.dt))}",
    ]
    if any(spec.current):
        lines.append(f"current = {_toml_value([float(c) for c in spec.current])}")
    lines += ["", "[usv]", f"position = {_toml_value(list(spec.usv_position))}"]
    lines.append(f"model = {_toml_value(spec.model)}")
    for key, default in USV_MODEL_DEFAULTS.items():
        value = float(getattr(spec, key))
        if value != default:
            lines.append(f"{key} = {_toml_value(value)}")
    lines += [
        "",
        "[hrov]",
        f"position = {_toml_value(list(spec.hrov_position))}",
        f"route = {_toml_value([list(w) for w in spec.route])}",
        f"speed = {_toml_value(float(spec.hrov_speed))}",
    ]
    for o in spec.obstacles:
        lines += ["", "[[obstacle]]"]
        for key in _OBSTACLE_KEYS:
            value = getattr(o, key)
            value = list(value) if key == "position" else float(value)
            lines.append(f"{key} = {_toml_value(value)}")
    seed = spec.noise_seed
    if spec.noise_position_std or spec.noise_velocity_std or seed != 0:
        lines += [
            "",
            "[noise]",
            f"position_std = {_toml_value(float(spec.noise_position_std))}",
            f"velocity_std = {_toml_value(float(spec.noise_velocity_std))}",
            f"seed = {_toml_value(list(seed) if isinstance(seed, tuple) else seed)}",
        ]
    if spec.params:
        lines += ["", "[params]"]
        for key in ALL_PARAM_KEYS:  # SPEC §4 order
            if key in spec.params:
                lines.append(f"{key} = {_toml_value(spec.params[key])}")
    return "\n".join(lines) + "\n"


def write_scenario(spec: ScenarioSpec, path: str | os.PathLike) -> None:
    """Write the scenario as a TOML file (atomically)."""
    atomic_write(path, dumps_scenario(spec).encode())


def atomic_write(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename.

    An existing file at ``path`` is never left truncated or half written.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; use the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# --------------------------------------------------------------------------------------
# The built-in paper scenario (SPEC §4, paper §IV-A).

PAPER_OBSTACLES = (
    ObstacleSpec(12.0, 7.0, 2.0, 0.75, 180.0, (75.0, 0.0, 0.0)),
    ObstacleSpec(4.0, 2.0, 1.0, 0.55, 90.0, (130.0, -60.0, 0.0)),
    ObstacleSpec(4.5, 2.5, 1.5, 0.15, 0.0, (150.0, 0.0, 0.0)),
)


def paper_scenario(planner: str = "tta-vo") -> ScenarioSpec:
    """The paper's three-vessel encounter with its parameters (SPEC §4), 250 s at 0.1 s.

    The HROV starts at (0, 0, −15) and follows +x at 1.2 m/s; the USV starts at the
    origin at rest. All parameters are the SPEC §4 defaults (the paper's).
    """
    return ScenarioSpec(
        duration=250.0,
        dt=0.1,
        usv_position=(0.0, 0.0, 0.0),
        hrov_position=(0.0, 0.0, -15.0),
        route=((0.0, 0.0), (400.0, 0.0)),
        hrov_speed=1.2,
        obstacles=PAPER_OBSTACLES,
        planner=_string("paper_scenario", "planner", planner, PLANNERS),
    )


# --------------------------------------------------------------------------------------
# Building the traced inputs.


@dataclasses.dataclass(frozen=True)
class Simulation:
    """Everything ``rollout`` needs for one scenario file.

    Attributes:
        config: static planner options.
        params: traced parameters.
        scenario: traced scenario (obstacles padded to the slot count).
        n_steps: static number of steps K.
        model: static USV model name.
        n_obstacles: real obstacle count (the first slots are the active ones).
    """

    config: Config
    params: Params
    scenario: Scenario
    n_steps: int
    model: str
    n_obstacles: int


def noise_key_data(seed: int | tuple[int, int]) -> np.ndarray:
    """(2,) uint32 raw key data: [seed >> 32, seed & 0xffffffff], or (hi, lo) as given.

    For seeds below 2³² this equals ``jax.random.key_data(jax.random.PRNGKey(seed))``
    (threefry).
    """
    if isinstance(seed, tuple):
        return np.asarray(seed, np.uint32)
    return np.asarray([(seed >> 32) & 0xFFFFFFFF, seed & 0xFFFFFFFF], np.uint32)


def build(
    spec: ScenarioSpec,
    max_obstacles: int = DEFAULT_MAX_OBSTACLES,
    max_waypoints: int | None = None,
    dtype: Any = None,
    base_config: Config | None = None,
) -> Simulation:
    """Build the traced Scenario, Params and the static Config of a ScenarioSpec.

    Args:
        spec: a validated scenario.
        max_obstacles: obstacle slot count N (inactive slots are padded copies with
            ``active = False``).
        max_waypoints: route slot count R (default: the route's length, at least 2);
            the route is padded by repeating its last waypoint.
        dtype: float dtype (default: JAX's default float, float64 under x64).
        base_config: Config whose non-SPEC fields (envelope mode, VO settings) are
            kept; the planner and the static SPEC §4 keys come from ``spec``.
    """
    dtype = dtype or jnp.result_type(float)
    n_obs = len(spec.obstacles)
    if n_obs > max_obstacles:
        raise ScenarioError(
            "<scenario>",
            "obstacle",
            f"{n_obs} obstacles exceed the slot limit of {max_obstacles}",
        )
    n_route = len(spec.route)
    slots = max(2, n_route) if max_waypoints is None else max_waypoints
    if n_route > slots:
        raise ScenarioError(
            "<scenario>", "hrov.route", f"{n_route} waypoints exceed the limit {slots}"
        )
    resolved = spec.resolved_params()
    config = (base_config or Config()).replace(
        planner=spec.planner, **{k: resolved[k] for k in STATIC_KEYS}
    )
    params = Params.create(dtype, **{k: resolved[k] for k in PARAM_KEYS})

    def pad(rows: list[list[float]], n: int, fill: list[float]) -> np.ndarray:
        return np.asarray(rows + [fill] * (n - len(rows)), np.float64)

    dims = pad(
        [[o.length, o.beam, o.draft] for o in spec.obstacles],
        max_obstacles,
        [1.0, 1.0, 1.0],
    )
    position = pad(
        [list(o.position) for o in spec.obstacles], max_obstacles, [1e6, 1e6, 0.0]
    )
    speed = pad([[o.speed] for o in spec.obstacles], max_obstacles, [0.0])[:, 0]
    heading_deg = pad([[o.heading_deg] for o in spec.obstacles], max_obstacles, [0.0])[
        :, 0
    ]
    heading = jnp.deg2rad(jnp.asarray(heading_deg, dtype))
    speed_j = jnp.asarray(speed, dtype)
    velocity = speed_j[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    obstacles = Obstacles(
        position=jnp.asarray(position, dtype),
        velocity=velocity,
        heading=heading,
        length=jnp.asarray(dims[:, 0], dtype),
        beam=jnp.asarray(dims[:, 1], dtype),
        draft=jnp.asarray(dims[:, 2], dtype),
        active=jnp.arange(max_obstacles) < n_obs,
    )
    route = pad([list(w) for w in spec.route], slots, list(spec.route[-1]))
    scenario = Scenario(
        dt=jnp.asarray(spec.dt, dtype),
        usv_position=jnp.asarray(spec.usv_position, dtype),
        hrov_position=jnp.asarray(spec.hrov_position, dtype),
        route=jnp.asarray(route, dtype),
        route_count=jnp.asarray(n_route, jnp.int32),
        hrov_speed=jnp.asarray(spec.hrov_speed, dtype),
        obstacles=obstacles,
        current=jnp.asarray(spec.current, dtype),
        obstacle_noise=jnp.asarray(
            [spec.noise_position_std, spec.noise_velocity_std], dtype
        ),
        noise_key=jnp.asarray(noise_key_data(spec.noise_seed)),
        surge_time_constant=jnp.asarray(spec.surge_time_constant, dtype),
        heading_time_constant=jnp.asarray(spec.heading_time_constant, dtype),
        yaw_rate_max=jnp.asarray(spec.yaw_rate_max, dtype),
    )
    return Simulation(config, params, scenario, spec.n_steps, spec.model, n_obs)


# --------------------------------------------------------------------------------------
# Trajectory files (SPEC §7).

# Arrays with an obstacle-slot axis (axis 1), sliced to the active slots on writing.
_SLOT_AXIS_KEYS = (
    "p_obs",
    "v_obs",
    "p_obs_seen",
    "v_obs_seen",
    "psi_obs",
    "r_disc",
    "r_tether",
    "d_bd",
    "hull",
    "in_risk",
)


def params_record(spec: ScenarioSpec) -> dict[str, Any]:
    """Every parameter used, keyed as SPEC §4, plus dt, planner, model, route, speed."""
    record: dict[str, Any] = spec.resolved_params()
    record.update(
        dt=spec.dt,
        duration=spec.duration,
        n_steps=spec.n_steps,
        planner=spec.planner,
        model=spec.model,
        route=[list(w) for w in spec.route],
        speed=spec.hrov_speed,
        surge_time_constant=spec.surge_time_constant,
        heading_time_constant=spec.heading_time_constant,
        yaw_rate_max=spec.yaw_rate_max,
        current=list(spec.current),
    )
    return record


def config_record(config: Config) -> dict[str, Any]:
    """The full static Config as JSON-able values."""
    return dataclasses.asdict(config)


def trajectory_arrays(
    trajectory: Any,
    sim: Simulation,
    spec: ScenarioSpec,
    metrics: Mapping[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """The SPEC §7 ``.npz`` contents of a recorded rollout.

    Args:
        trajectory: the :class:`~ttavo_jax.sim.rollout.Trajectory` (any dataclass of
            (K, …) arrays with those field names).
        sim: what was simulated (slot count, config).
        spec: the scenario (for the parameter record and the TOML text).
        metrics: optional per-run metrics (JSON-able), stored as ``metrics``.

    Returns:
        name → numpy array; obstacle axes hold only the active slots.
    """
    n = sim.n_obstacles
    out: dict[str, np.ndarray] = {}
    for field in dataclasses.fields(trajectory):
        value = np.asarray(jax.device_get(getattr(trajectory, field.name)))
        if field.name in _SLOT_AXIS_KEYS:
            value = value[:, :n]
        out[field.name] = value
    obs = sim.scenario.obstacles
    out["obs_dims"] = np.stack(
        [np.asarray(obs.length), np.asarray(obs.beam), np.asarray(obs.draft)], -1
    )[:n]
    out["obs_active"] = np.asarray(obs.active)[:n]
    out["params"] = np.asarray(json.dumps(params_record(spec)))
    out["config"] = np.asarray(json.dumps(config_record(sim.config)))
    out["scenario"] = np.asarray(dumps_scenario(spec))
    if metrics is not None:
        out["metrics"] = np.asarray(json.dumps(metrics))
    return out


def save_trajectory(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a trajectory ``.npz`` atomically (an existing file is replaced whole)."""
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write(path, buffer.getvalue())


def load_trajectory(path: str | os.PathLike) -> dict[str, Any]:
    """Read a trajectory file: arrays as numpy, ``params``/``config``/``metrics``
    decoded from JSON, ``scenario`` as TOML text."""
    with np.load(path, allow_pickle=False) as f:
        out: dict[str, Any] = {k: f[k] for k in f.files}
    for key in ("params", "config", "metrics"):
        if key in out:
            out[key] = json.loads(str(out[key]))
    if "scenario" in out:
        out["scenario"] = str(out["scenario"])
    return out
