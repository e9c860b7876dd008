"""Parameter points of a sweep: the base point and the ``[[grid]]`` products.

The base point is the docs/method.md §4 defaults, overridden by the sweep file's
``[params]`` and then by a ``--params`` file. Each ``[[grid]]`` table is a Cartesian
product over §4 keys (traced or static), ``planner`` and ``model``, resolved over the
base point; the sweep's points are the concatenation of the products. A point that
appears in several tables with the same label runs once; two points with one label,
or one point under two labels, and an empty table are ConfigErrors (docs/files.md).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping
from typing import Any

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.params import check_param, check_params, load_params_file
from ttavo_jax.config.planner_ref import planner_param, planner_reference
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.core.types import (
    MODELS,
    PARAM_KEYS,
    STATIC_KEYS,
    Config,
    Params,
)
from ttavo_jax.sim.encounters import EncounterSpec
from ttavo_jax.sim.spec import PARAM_DEFAULTS, STATIC_DEFAULTS

# Column order of the point settings (planner and model first, then §4).
SETTING_KEYS = ("planner", "model") + STATIC_KEYS

# Short names of the docs/method.md §3 extensions in automatic point labels.
EXTENSION_NAMES = {
    ("risk_screening", "domain"): "domain-risk",
    ("emergency", "max-clearance"): "max-clearance",
    ("tether_constraint", "soft"): "soft-tether",
    ("recovery_guard", True): "recovery-guard",
}


@dataclasses.dataclass(frozen=True)
class Point:
    """One parameter point: static settings and traced values, fully resolved.

    Attributes:
        label: name in tables and figures (unique within a sweep).
        settings: (key, value) for ``planner``, ``model`` and every static §4 key.
        traced: (key, value) for every traced §4 key (:data:`PARAM_KEYS`).
        planner_params: (key, value) for the plug-in planner's own parameters that
            the sweep sets (the rest take the planner's defaults).
    """

    label: str
    settings: tuple[tuple[str, Any], ...]
    traced: tuple[tuple[str, float], ...]
    planner_params: tuple[tuple[str, float], ...] = ()

    @property
    def setting(self) -> dict[str, Any]:
        return dict(self.settings)

    @property
    def values(self) -> dict[str, float]:
        return dict(self.traced)

    def config(self) -> Config:
        s = self.setting
        return Config().replace(planner=s["planner"], **{k: s[k] for k in STATIC_KEYS})

    @property
    def model(self) -> str:
        return self.setting["model"]

    @property
    def group(self) -> tuple[Config, str]:
        """The static combination: one compilation each."""
        return self.config(), self.model

    def params(self, dtype: Any) -> Params:
        own = {**load_planner(self.setting["planner"]).defaults()}
        own.update(self.planner_params)
        return Params.create(dtype, own, **self.values)

    def file_params(self) -> dict[str, Any]:
        """The scenario file's ``[params]``: every key that differs from §4."""
        s = self.setting
        out: dict[str, Any] = {
            k: s[k] for k in STATIC_KEYS if s[k] != STATIC_DEFAULTS[k]
        }
        out.update({k: v for k, v in self.traced if v != PARAM_DEFAULTS[k]})
        return out


def setting_value(ctx: str, key: str, name: str, value: Any) -> Any:
    """Validate one grid / params value (a §4 key, ``planner`` or ``model``);
    ``key`` is the full key path for messages."""
    if name == "planner":
        return planner_reference(ctx, key, value)
    if name == "model":
        return kit.choice(ctx, key, value, MODELS)
    if name not in PARAM_KEYS and name not in STATIC_KEYS:
        return value  # a plug-in planner's own parameter: checked per point
    try:
        return check_param(ctx, name, value, prefix="")
    except ConfigError as err:
        raise ConfigError(ctx, key, err.message) from None


def base_point(ctx: str, data: Mapping[str, Any], model: str, params_file):
    """Base point (§4 defaults < ``[params]`` < ``--params``) and each key's file."""
    base: dict[str, Any] = {
        "planner": "tta-vo",
        "model": model,
        **STATIC_DEFAULTS,
        **PARAM_DEFAULTS,
    }
    sources: dict[str, str] = {"": ctx}
    params = dict(kit.table(ctx, "params", data.get("params", {})))
    params |= kit.table(ctx, "planner_params", data.get("planner_params", {}))
    for key, value in params.items():
        base[key] = setting_value(ctx, f"params.{key}", key, value)
        sources[key] = ctx
    if params_file is not None:
        for key, value in load_params_file(params_file).items():
            base[key] = value
            sources[key] = str(params_file)
    return base, sources


def _grid_tables(ctx: str, data: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The ``[[grid]]`` tables (a single ``[grid]`` is one); none: the base point."""
    if "grid" not in data:
        return [{}]
    raw = data["grid"]
    if isinstance(raw, dict):
        if not raw:
            raise ConfigError(ctx, "grid", _EMPTY_GRID)
        return [raw]
    if not isinstance(raw, list) or not all(isinstance(g, dict) for g in raw):
        raise ConfigError(
            ctx, "grid", "must be a table or an array of tables ([[grid]])"
        )
    for g, table in enumerate(raw):
        if not table:
            raise ConfigError(
                ctx, f"grid[{g}]" if len(raw) > 1 else "grid", _EMPTY_GRID
            )
    return raw or [{}]


_EMPTY_GRID = (
    "empty grid table: name at least one key, or give it a label to run the base "
    "point (a sweep without [[grid]] runs the base point)"
)


def _grid_axes(ctx: str, prefix: str, table: Mapping[str, Any]):
    """A grid table's (key, checked values) axes, in file order."""
    axes: list[tuple[str, list[Any]]] = []
    for key, raw in table.items():
        if key == "label":
            continue
        values = raw if isinstance(raw, list) else [raw]
        if not values:
            raise ConfigError(ctx, f"{prefix}{key}", "must list at least one value")
        checked = []
        for j, v in enumerate(values):
            sub = f"{prefix}{key}[{j}]" if isinstance(raw, list) else f"{prefix}{key}"
            checked.append(setting_value(ctx, sub, key, v))
        axes.append((key, checked))
    return axes


def grid_points(ctx, data, base, sources, generator: EncounterSpec) -> list[Point]:
    """Every grid table's product, resolved over the base point; a point equal to an
    earlier one with the same label runs once; equal labels otherwise are an error."""
    tables = _grid_tables(ctx, data)
    points: list[Point] = []
    where: list[str] = []  # the grid table of each point (messages)
    for g, table in enumerate(tables):
        prefix = f"grid[{g}]." if len(tables) > 1 else "grid."
        label = table.get("label")
        if label is not None and (not isinstance(label, str) or not label):
            raise ConfigError(ctx, f"{prefix}label", "must be a non-empty string")
        axes = _grid_axes(ctx, prefix, table)
        grid_keys = {k for k, _ in axes}
        combos = list(itertools.product(*(v for _, v in axes)))
        for combo in combos:
            resolved = {**base, **dict(zip([k for k, _ in axes], combo, strict=True))}
            _cross_check(ctx, prefix, resolved, sources, grid_keys, generator)
            point = Point(
                _point_label(label, resolved, base, axes, len(combos)),
                tuple((k, resolved[k]) for k in SETTING_KEYS),
                tuple((k, float(resolved[k])) for k in PARAM_KEYS),
                _planner_params(ctx, prefix, resolved, grid_keys),
            )
            if point in points:  # the same point, the same label: run once
                continue
            _check_unique(ctx, prefix, label, point, points, where)
            points.append(point)
            where.append(prefix.rstrip("."))
    _check_base_keys(ctx, base, points)
    return points


def _check_base_keys(ctx, base, points: list[Point]) -> None:
    """Every plug-in key of the base point is declared by some point's planner."""
    used = {k for p in points for k, _ in p.planner_params}
    for key in sorted(set(base) - set(SETTING_KEYS) - set(PARAM_KEYS) - used):
        planner = load_planner(points[0].setting["planner"]) if points else None
        planner_param(ctx, f"params.{key}", planner, key, base[key])


def _planner_params(ctx, prefix, resolved, grid_keys) -> tuple:
    """A point's plug-in parameters: the keys its planner declares; a grid key the
    planner does not declare is an error, a base key it does not declare is left."""
    planner = load_planner(resolved["planner"])
    declared = {p.name for p in planner.params}
    own = []
    for key in sorted(set(resolved) - set(SETTING_KEYS) - set(PARAM_KEYS)):
        if key not in declared and key not in grid_keys:
            continue
        where = prefix + key if key in grid_keys else f"params.{key}"
        own.append((key, planner_param(ctx, where, planner, key, resolved[key])))
    return tuple(own)


def _check_unique(ctx, prefix, label, point: Point, points, where) -> None:
    key = f"{prefix}label" if label is not None else prefix.rstrip(".")
    for j, other in enumerate(points):
        if other.label == point.label:
            raise ConfigError(
                ctx,
                key,
                f"point label {point.label!r} is also point {j}'s ({where[j]}): "
                "labels must be unique (give the points distinct labels)",
            )
        same = (other.settings, other.traced, other.planner_params)
        if same == (point.settings, point.traced, point.planner_params):
            raise ConfigError(
                ctx,
                key,
                f"point {point.label!r} has the same settings as point {j} "
                f"{other.label!r} ({where[j]}): each point runs once, under one label",
            )


def _cross_check(ctx, prefix, resolved, sources, grid_keys, generator) -> None:
    """Cross-parameter checks (speed range, L0 vs the deepest HROV…) of one point."""
    try:
        check_params(
            resolved,
            {**sources, **{k: ctx for k in grid_keys}},
            (0.0, 0.0, -generator.hrov_depth[1]),
            (0.0, 0.0, 0.0),
            prefix="",
        )
    except ConfigError as err:
        key = err.key
        if key in grid_keys:
            key = prefix + key
        elif sources.get(key) == ctx:
            key = "params." + key
        raise ConfigError(err.file, key, err.message) from None


def format_value(value: Any) -> str:
    """A setting's text in labels and tables (``true``, ``0.5``, ``tta-vo``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _auto_label(settings: Mapping[str, Any], base: Mapping[str, Any]) -> str:
    """``planner`` plus what differs from the sweep's base point."""
    parts = [str(settings["planner"])]
    extra = tuple(sorted(set(settings) - set(SETTING_KEYS) - set(PARAM_KEYS)))
    for key in SETTING_KEYS[1:] + PARAM_KEYS + extra:
        value = settings[key]
        if value != base.get(key):
            parts.append(
                EXTENSION_NAMES.get((key, value), f"{key}={format_value(value)}")
            )
    return "+".join(parts)


def _point_label(label, resolved, base, axes, n_combos: int) -> str:
    if label is None:
        return _auto_label(resolved, base)
    if n_combos == 1:
        return label
    varying = [k for k, v in axes if len(v) > 1]
    return (
        f"{label}("
        + ",".join(f"{k}={format_value(resolved[k])}" for k in varying)
        + ")"
    )
