"""The ``[generator]`` table of sweep and tune files: the encounter generator.

Every key is optional; the defaults are those of
:class:`~ttavo_jax.sim.encounters.EncounterSpec`.
Ranges are ``[low, high]`` pairs (or one number: low = high) drawn uniformly per vessel
or per scenario by :mod:`ttavo_jax.sim.encounters`; docs/files.md lists every key with
its unit and bounds.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES, EncounterSpec

# Range keys: (lower bound, bound inclusive).
RANGE_KEYS = {
    "length": (0.0, False),
    "beam_ratio": (0.0, False),
    "draft": (0.0, False),
    "miss_distance": (0.0, True),
    "cpa_time": (0.0, True),
    "speed_head_on": (0.0, True),
    "speed_crossing": (0.0, True),
    "speed_overtaking": (0.0, True),
    "speed_overtaken": (0.0, True),
    "crossing_course_deg": (0.0, True),
    "turn_angle_deg": (-180.0, True),
    "leg_length": (0.0, False),
    "hrov_depth": (0.0, True),
    "hrov_speed": (0.0, True),
    "current_speed": (0.0, True),
    "noise_position_std": (0.0, True),
    "noise_velocity_std": (0.0, True),
}
RANGE_UPPER = {"crossing_course_deg": 180.0, "turn_angle_deg": 180.0}
# Scalar keys: lower bound, inclusive unless the key is in POSITIVE_SCALARS.
SCALAR_KEYS = {
    "start_distance": 0.0,
    "course_spread_deg": 0.0,
    "surge_time_constant": 0.0,
    "heading_time_constant": 0.0,
    "yaw_rate_max": 0.0,
}
POSITIVE_SCALARS = ("surge_time_constant", "heading_time_constant", "yaw_rate_max")
# Integer range keys: (minimum, maximum).
INT_RANGE_KEYS = {"vessels": (1, 16), "route_turns": (0, 16)}
INT_RANGE_LIMITS = {
    "vessels": "at most 16 vessel slots",
    "route_turns": "at most 16 turns",
}
KEYS = ("encounter", *RANGE_KEYS, *SCALAR_KEYS, *INT_RANGE_KEYS)


def parse_generator(file: str, table: Mapping[str, Any]) -> EncounterSpec:
    """Validate a ``[generator]`` table into an :class:`EncounterSpec`.

    Raises:
        ConfigError: an unknown key or a value out of its bounds (names
            ``generator.<key>``, with ``[j]`` for an element of a pair).
    """
    kit.check_keys(file, "generator.", table, optional=KEYS)
    values: dict[str, Any] = {}
    if "encounter" in table:
        values["encounter"] = _encounter_types(file, table["encounter"])
    for key, (lower, inclusive) in RANGE_KEYS.items():
        if key in table:
            full = f"generator.{key}"
            values[key] = kit.number_range(file, full, table[key], lower, inclusive)
            if key in RANGE_UPPER:
                kit.at_most(file, full, values[key][1], RANGE_UPPER[key])
    for key, lower in SCALAR_KEYS.items():
        if key in table:
            inclusive = key not in POSITIVE_SCALARS
            values[key] = kit.at_least(
                file, f"generator.{key}", table[key], lower, inclusive
            )
    for key, (lower, upper) in INT_RANGE_KEYS.items():
        if key in table:
            values[key] = _int_range(file, key, table[key], lower, upper)
    return EncounterSpec(**values)


def _int_range(file: str, key: str, value: Any, lower: int, upper: int):
    lo, hi = kit.integer_range(file, f"generator.{key}", value, lower)
    if hi > upper:
        raise ConfigError(file, f"generator.{key}", INT_RANGE_LIMITS[key])
    return lo, hi


def _encounter_types(file: str, raw: Any) -> tuple[str, ...]:
    """``encounter``: one type, ``"mix"`` (every type) or an array of them."""
    names = raw if isinstance(raw, list) else [raw]
    if not names:
        raise ConfigError(file, "generator.encounter", "must name at least one type")
    types: list[str] = []
    for j, name in enumerate(names):
        key = "generator.encounter" + (f"[{j}]" if isinstance(raw, list) else "")
        kit.choice(file, key, name, (*ENCOUNTER_TYPES, "mix"))
        for t in ENCOUNTER_TYPES if name == "mix" else (name,):
            if t not in types:
                types.append(t)
    return tuple(types)
