"""Scenario files (docs/files.md): read, validate and write one encounter.

A scenario file (TOML) is read with :mod:`tomllib` and validated key by key into a
:class:`~ttavo_jax.sim.spec.ScenarioSpec` (plain Python values); every malformed file
raises :class:`~ttavo_jax.config.kit.ConfigError`, one line
``<file>: <key>: <message>``. :func:`~ttavo_jax.config.scenario_text.dumps_scenario`
writes a spec back as TOML text that parses to the same spec,
:func:`ttavo_jax.io.scenario.write_scenario` writes it to a file, and
:func:`ttavo_jax.config.scenario_arg.load_scenario_arg` reads any scenario named on the
command line. :func:`ttavo_jax.sim.build.build` turns a spec into the
traced inputs of a rollout. The built-in scenarios (``builtin:NAME`` on the command
line, :func:`builtin_scenarios`) are the scenario files in
``ttavo_jax/config/defaults``; :func:`paper_scenario` is ``builtin:paper``.

Besides the core keys, these optional keys exist so that a sweep-generated encounter
can be exported and rerun exactly:

* ``[scenario] current = [cx, cy]`` m/s, a constant current added to the USV's ground
  velocity (default ``[0, 0]``);
* ``[usv] surge_time_constant`` (s, 2.0), ``heading_time_constant`` (s, 1.5),
  ``yaw_rate_max`` (rad/s, 0.3): the ``first-order`` model's lags and yaw-rate limit;
* ``[noise] position_std`` (m, 0), ``velocity_std`` (m/s, 0), ``seed`` (int ≥ 0, or the
  raw key data ``[hi, lo]`` of a ``jax.random`` key, 0): Gaussian noise on what the
  planner sees of the obstacles (the metrics always use the true state).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from importlib import resources
from typing import Any

from ttavo_jax.config import imazu, kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.params import check_param, check_params
from ttavo_jax.config.planner_ref import planner_param, planner_reference
from ttavo_jax.config.scenario_text import OBSTACLE_KEYS, dumps_scenario
from ttavo_jax.core.types import MODELS
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.sim.spec import (
    DEFAULT_MAX_OBSTACLES,
    NOISE_DEFAULTS,
    PARAM_DEFAULTS,
    STATIC_DEFAULTS,
    USV_MODEL_DEFAULTS,
    ObstacleSpec,
    ScenarioSpec,
)

TOP_REQUIRED = ("scenario", "usv", "hrov")
TOP_OPTIONAL = ("planner", "obstacle", "params", "planner_params", "noise")
TRIPLE = "a triple [x, y, z]"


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
        ConfigError: on the first problem found.
    """
    ctx = str(file)
    data = kit.table(ctx, "(document)", data)
    kit.check_keys(ctx, "", data, TOP_REQUIRED, TOP_OPTIONAL)
    planner = "tta-vo"
    if "planner" in data:
        planner = planner_reference(ctx, "planner", data["planner"])
    run = _parse_run(ctx, kit.table(ctx, "scenario", data["scenario"]))
    usv = _parse_usv(ctx, kit.table(ctx, "usv", data["usv"]))
    hrov = _parse_hrov(ctx, kit.table(ctx, "hrov", data["hrov"]))
    obstacles = _parse_obstacles(ctx, data.get("obstacle"), max_obstacles)
    noise = _parse_noise(ctx, data.get("noise"))

    params: dict[str, Any] = {}
    src = {"": ctx, **(sources or {})}
    if "params" in data:
        table = kit.table(ctx, "params", data["params"])
        for name, value in table.items():
            params[name] = check_param(src.get(name, ctx), name, value)
    own = {}
    if "planner_params" in data:
        table = kit.table(ctx, "planner_params", data["planner_params"])
        chosen = load_planner(planner)
        for name, value in table.items():
            key = f"planner_params.{name}"
            own[name] = planner_param(ctx, key, chosen, name, value)
    resolved = {**PARAM_DEFAULTS, **STATIC_DEFAULTS, **params}
    start = (*hrov["route"][0], hrov["hrov_position"][2])
    check_params(resolved, src, start, usv["usv_position"])
    return ScenarioSpec(
        **run,
        **usv,
        **hrov,
        **noise,
        obstacles=obstacles,
        planner=planner,
        planner_params=own,
        params=params,
    )


def _parse_run(ctx: str, sc: Mapping[str, Any]) -> dict[str, Any]:
    """``[scenario]``: duration, dt (s) and the current (m/s)."""
    kit.check_keys(ctx, "scenario.", sc, ("duration", "dt"), ("current",))
    duration = kit.positive(ctx, "scenario.duration", sc["duration"])
    dt = kit.positive(ctx, "scenario.dt", sc["dt"])
    kit.steps(ctx, "scenario.duration", duration, dt)
    current = (0.0, 0.0)
    if "current" in sc:
        current = kit.vector(
            ctx, "scenario.current", sc["current"], 2, "a pair [cx, cy]"
        )
    return {"duration": duration, "dt": dt, "current": current}


def _parse_usv(ctx: str, usv: Mapping[str, Any]) -> dict[str, Any]:
    """``[usv]``: start position (m), model and the first-order model's constants."""
    kit.check_keys(ctx, "usv.", usv, ("position",), ("model", *USV_MODEL_DEFAULTS))
    out: dict[str, Any] = {
        "usv_position": kit.vector(ctx, "usv.position", usv["position"], 3, TRIPLE),
        "model": "kinematic",
    }
    if "model" in usv:
        out["model"] = kit.choice(ctx, "usv.model", usv["model"], MODELS)
    for key, default in USV_MODEL_DEFAULTS.items():
        out[key] = kit.positive(ctx, f"usv.{key}", usv[key]) if key in usv else default
    return out


def _parse_hrov(ctx: str, hrov: Mapping[str, Any]) -> dict[str, Any]:
    """``[hrov]``: start position (m, z ≤ 0), route (m) starting there, speed (m/s)."""
    kit.check_keys(ctx, "hrov.", hrov, ("position", "route", "speed"))
    position = kit.vector(ctx, "hrov.position", hrov["position"], 3, TRIPLE)
    if position[2] > 0:
        raise ConfigError(
            ctx,
            "hrov.position[2]",
            f"the HROV must be at or below the surface (z ≤ 0), got {position[2]:g}",
        )
    route_raw = hrov["route"]
    if not isinstance(route_raw, list):
        raise ConfigError(
            ctx,
            "hrov.route",
            f"must be an array of [x, y], got {kit.type_name(route_raw)}",
        )
    if not route_raw:
        raise ConfigError(ctx, "hrov.route", "must have at least one waypoint")
    route = tuple(
        kit.vector(ctx, f"hrov.route[{j}]", w, 2, "a pair [x, y]")
        for j, w in enumerate(route_raw)
    )
    if any(abs(a - b) > 1e-9 for a, b in zip(route[0], position[:2], strict=True)):
        raise ConfigError(
            ctx,
            "hrov.route[0]",
            f"the first waypoint {list(route[0])} must be the start "
            f"hrov.position[:2] = {list(position[:2])}",
        )
    speed = kit.nonnegative(ctx, "hrov.speed", hrov["speed"])
    return {"hrov_position": position, "route": route, "hrov_speed": speed}


def _parse_obstacles(
    ctx: str, raw: Any, max_obstacles: int
) -> tuple[ObstacleSpec, ...]:
    """``[[obstacle]]`` tables: L, B, D > 0 (m), speed ≥ 0 (m/s), heading (deg)."""
    if raw is None:
        return ()
    raw = kit.table_array(ctx, "obstacle", raw)
    if len(raw) > max_obstacles:
        raise ConfigError(
            ctx,
            "obstacle",
            f"{len(raw)} obstacles exceed the slot limit of {max_obstacles}",
        )
    obstacles = []
    for i, o in enumerate(raw):
        pre = f"obstacle[{i}]."
        kit.check_keys(ctx, pre, o, OBSTACLE_KEYS)
        obstacles.append(
            ObstacleSpec(
                length=kit.positive(ctx, pre + "length", o["length"]),
                beam=kit.positive(ctx, pre + "beam", o["beam"]),
                draft=kit.positive(ctx, pre + "draft", o["draft"]),
                speed=kit.nonnegative(ctx, pre + "speed", o["speed"]),
                heading_deg=kit.number(ctx, pre + "heading_deg", o["heading_deg"]),
                position=kit.vector(ctx, pre + "position", o["position"], 3, TRIPLE),
            )
        )
    return tuple(obstacles)


def _parse_noise(ctx: str, raw: Any) -> dict[str, Any]:
    """``[noise]``: observation noise std (m, m/s) and its seed."""
    noise = dict(NOISE_DEFAULTS)
    if raw is not None:
        nz = kit.table(ctx, "noise", raw)
        kit.check_keys(ctx, "noise.", nz, (), tuple(NOISE_DEFAULTS))
        for k in ("position_std", "velocity_std"):
            if k in nz:
                noise[k] = kit.nonnegative(ctx, f"noise.{k}", nz[k])
        if "seed" in nz:
            noise["seed"] = _seed(ctx, nz["seed"])
    return {f"noise_{k}": v for k, v in noise.items()}


def _seed(ctx: str, value: Any) -> int | tuple[int, int]:
    """An integer seed ≥ 0, or raw key data [hi, lo] of two uint32."""
    if isinstance(value, list):
        if len(value) != 2:
            raise ConfigError(
                ctx, "noise.seed", "raw key data must be a pair [hi, lo] of uint32"
            )
        pair = tuple(
            kit.integer(ctx, f"noise.seed[{j}]", v, 0) for j, v in enumerate(value)
        )
        if any(v >= kit.UINT32_LIMIT for v in pair):
            raise ConfigError(ctx, "noise.seed", "raw key data must be uint32")
        return pair
    return kit.integer(ctx, "noise.seed", value, 0)


def load_scenario(
    path: str | os.PathLike, max_obstacles: int = DEFAULT_MAX_OBSTACLES
) -> ScenarioSpec:
    """Read and validate a scenario file (docs/files.md)."""
    return parse_scenario(kit.read_toml(path), path, max_obstacles)


# --------------------------------------------------------------------------------------
# Built-in scenarios: the scenario files in ttavo_jax/config/defaults (builtin:NAME).

BUILTIN_PREFIX = "builtin:"


def _defaults():
    return resources.files("ttavo_jax.config") / "defaults"


def default_text(filename: str) -> str:
    """The text of a file in ``ttavo_jax/config/defaults`` (e.g. ``"sweep.toml"``)."""
    return (_defaults() / filename).read_text(encoding="utf-8")


def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios, sorted (e.g. ``["paper"]``).

    These are the files of ``ttavo_jax/config/defaults`` with a ``[scenario]`` table
    (the default sweep and tune files there are not scenarios) and Imazu's 22
    situations ``imazu-01`` … ``imazu-22`` (:mod:`ttavo_jax.config.imazu`).
    """
    names = []
    for entry in _defaults().iterdir():
        if entry.name.endswith(".toml"):
            if "scenario" in tomllib.loads(entry.read_text(encoding="utf-8")):
                names.append(entry.name[: -len(".toml")])
    return sorted(names + imazu.names())


def load_builtin(name: str, max_obstacles: int = DEFAULT_MAX_OBSTACLES) -> ScenarioSpec:
    """A built-in scenario by name (``builtin:NAME`` on the command line).

    Raises:
        ConfigError: no such built-in scenario (the message lists them).
    """
    label = BUILTIN_PREFIX + name
    known = builtin_scenarios()
    if name not in known:
        files = [k for k in known if imazu.number(k) is None]
        raise ConfigError(
            label,
            "(file)",
            f"no such built-in scenario (have: {', '.join(files)}, "
            f"{imazu.names()[0]} … {imazu.names()[-1]})",
        )
    n = imazu.number(name)
    if n is None:
        text = default_text(f"{name}.toml")
    else:
        text = dumps_scenario(imazu.situation_spec(n))
    return parse_scenario(kit.loads_toml(text, label), label, max_obstacles)


def paper_scenario(planner: str = "tta-vo") -> ScenarioSpec:
    """The paper's three-vessel encounter (paper §IV-A), 250 s at 0.1 s.

    The built-in scenario ``paper``: the HROV starts at (0, 0, −15) and follows +x at
    1.2 m/s; the USV starts at the origin at rest. All parameters are the defaults of
    docs/method.md §4 (the paper's).

    Args:
        planner: ``tta-vo`` | ``planar-vo`` | ``basic-vo``.
    """
    planner = planner_reference("paper_scenario", "planner", planner)
    return load_builtin("paper").replace(planner=planner)
