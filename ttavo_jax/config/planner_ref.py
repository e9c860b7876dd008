"""Planner references and a plug-in's own parameters in files and options.

:func:`planner_reference` checks ``planner = …`` (a scenario, sweep or tune file,
``--planner``, ``--set planner=…``) and loads the planner, so that a plug-in that
cannot be imported fails before anything runs. :func:`planner_param` validates one
value against the planner's :class:`~ttavo_jax.planners.api.ParamSpec`
(docs/planners.md, docs/files.md).
"""

from __future__ import annotations

import math
from typing import Any

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.registry import BUILTIN, entry_points, load


def planner_reference(ctx: str, key: str, value: Any) -> str:
    """A planner reference that loads (``planners.registry``); returns it.

    Raises:
        ConfigError: not a string, or an unknown name (``FILE: KEY: …``).
        PlannerError: a plug-in that cannot be loaded (``REFERENCE: …``).
    """
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(
            ctx, key, f"expected a planner name, got {kit.type_name(value)}"
        )
    value = value.strip()
    if ":" not in value and value not in BUILTIN and value not in entry_points():
        names = ", ".join(sorted(BUILTIN) + sorted(set(entry_points()) - set(BUILTIN)))
        raise ConfigError(
            ctx,
            key,
            f"unknown planner {value!r}; one of {names}, or "
            "'package.module:object' or 'path/to/file.py:object'",
        )
    load(value)
    return value


def planner_param(ctx: str, key: str, planner: Planner, name: str, value: Any) -> float:
    """One of ``planner``'s own parameters (a finite number within its bounds).

    Raises:
        ConfigError: an undeclared name, a non-number or a value out of bounds.
    """
    specs = {p.name: p for p in planner.params}
    if name not in specs:
        declared = ", ".join(sorted(specs)) or "none"
        raise ConfigError(
            ctx,
            key,
            f"unknown parameter: not a docs/method.md §4 parameter, nor one of "
            f"planner {planner.name!r}'s (declared: {declared})",
        )
    spec = specs[name]
    x = kit.number(ctx, key, value)
    if not math.isfinite(x) or not spec.lower <= x <= spec.upper:
        raise ConfigError(
            ctx,
            key,
            f"must be in [{spec.lower:g}, {spec.upper:g}] {spec.unit}, got {x:g}",
        )
    return x
