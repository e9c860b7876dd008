"""Scenario text: a :class:`~ttavo_jax.sim.spec.ScenarioSpec` as TOML (docs/files.md).

A leaf of the configuration layer: the scenario parser
(:mod:`ttavo_jax.config.scenario`) and the trajectory writer
(:mod:`ttavo_jax.io.trajectory`) both use it, and neither imports the other for it.
Written by hand: the format is small.
"""

from __future__ import annotations

import json
import math
from typing import Any

from ttavo_jax.sim.spec import ALL_PARAM_KEYS, USV_MODEL_DEFAULTS, ScenarioSpec

OBSTACLE_KEYS = ("length", "beam", "draft", "speed", "heading_deg", "position")


def toml_value(value: Any) -> str:
    """One TOML value: booleans, integers, floats (always with a point), strings,
    arrays; ``repr`` of a float round-trips it exactly."""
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
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def dumps_scenario(spec: ScenarioSpec) -> str:
    """The scenario as TOML text; ``parse_scenario(tomllib.loads(...))`` inverts it."""
    v = toml_value
    lines = [f"planner = {v(spec.planner)}", "", "[scenario]"]
    lines += [f"duration = {v(float(spec.duration))}", f"dt = {v(float(spec.dt))}"]
    if any(spec.current):
        lines.append(f"current = {v([float(c) for c in spec.current])}")
    lines += ["", "[usv]", f"position = {v(list(spec.usv_position))}"]
    lines.append(f"model = {v(spec.model)}")
    for key, default in USV_MODEL_DEFAULTS.items():
        value = float(getattr(spec, key))
        if value != default:
            lines.append(f"{key} = {v(value)}")
    lines += [
        "",
        "[hrov]",
        f"position = {v(list(spec.hrov_position))}",
        f"route = {v([list(w) for w in spec.route])}",
        f"speed = {v(float(spec.hrov_speed))}",
    ]
    for o in spec.obstacles:
        lines += ["", "[[obstacle]]"]
        for key in OBSTACLE_KEYS:
            value = getattr(o, key)
            value = list(value) if key == "position" else float(value)
            lines.append(f"{key} = {v(value)}")
    seed = spec.noise_seed
    if spec.noise_position_std or spec.noise_velocity_std or seed != 0:
        lines += [
            "",
            "[noise]",
            f"position_std = {v(float(spec.noise_position_std))}",
            f"velocity_std = {v(float(spec.noise_velocity_std))}",
            f"seed = {v(list(seed) if isinstance(seed, tuple) else seed)}",
        ]
    if spec.params:
        lines += ["", "[params]"]
        for key in ALL_PARAM_KEYS:  # docs/method.md §4 order
            if key in spec.params:
                lines.append(f"{key} = {v(spec.params[key])}")
    if spec.planner_params:
        lines += ["", "[planner_params]"]
        for key, value in spec.planner_params.items():
            lines.append(f"{key} = {v(value)}")
    return "\n".join(lines) + "\n"
