"""The tuning file of ``ttavo tune``: schema, validation and parameter transforms.

A tuning file (TOML; the built-in default is the package file
``ttavo_jax/config/defaults/tune.toml``, :func:`default_text`) has these tables, every
key optional (docs/files.md lists each key and its check):

* ``[tune]``: ``name``, ``tune`` (the parameters to optimise: docs/method.md §4 keys
  among :data:`TUNABLE`, or the planner's own declared parameters), ``steps``,
  ``optimizer`` (:data:`OPTIMIZERS`),
  ``learning_rate``, ``gradient_clip``, ``batch_size``, ``train_scenarios``,
  ``validation_scenarios``, ``validate_every``, ``test_scenarios``, ``seed`` /
  ``validation_seed`` / ``test_seed`` (the three encounter sets are drawn from
  different seeds, so they are disjoint), ``duration``, ``dt``, ``model``, ``dtype``,
  ``select`` (:data:`SELECTIONS`), ``encounters`` (:data:`ENCOUNTER_SETS`: ``"all"``,
  or ``"avoidable"`` to train and validate only on encounters with a certificate of
  avoidability, docs/avoidability.md; the evaluation then reports both);
* ``[generator]``: encounter generator settings, as in a sweep file;
* ``[params]``: the starting point — docs/method.md §4 keys (static ones too: the
  planner variant and extensions under which the tuning runs) and ``planner`` (any
  planner reference whose planner is ``differentiable`` or declares a
  ``relaxation``, docs/planners.md);
* ``[planner_params]``: the start of the planner's own parameters (its declared
  defaults otherwise);
* ``[bounds]``: ``key = [low, high]``, optimise that key inside (low, high); a
  planner's own key defaults to its declared bounds;
* ``[temperatures]``: :class:`ttavo_jax.planners.tta_vo.soft.Temperatures`, the
  parameters of TTA-VO's relaxation (only for a planner tuned through one);
* ``[objective]``: :class:`ttavo_jax.core.soft_rollout.Objective`.

Parameters stay valid because the optimiser works on unconstrained raw values θ
(:class:`Transform`): ``log`` keys are p = p₀·e^θ (relative steps; keys whose start is
0 start at :data:`ZERO_START`), ``interval`` keys p = lo + (hi − lo)·σ(θ).

Every problem raises :class:`~ttavo_jax.config.kit.ConfigError`
(``<file>: <key>: <message>``) before anything is computed.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.sweep import parse_sweep
from ttavo_jax.core import soft_rollout
from ttavo_jax.core.types import MODELS, PARAM_KEYS, STATIC_KEYS, Config, Params
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.registry import for_config
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.planners.tta_vo import soft
from ttavo_jax.sim.encounters import EncounterSpec

# Tunable keys and their default transform: "log" (p₀·e^θ) or (low, high) (sigmoid).
TUNABLE: dict[str, str | tuple[float, float]] = {
    "weight_tracking": "log",
    "weight_smoothness": "log",
    "weight_speed": "log",
    "release_threshold": (0.5, 0.99),
    "horizon": (2.0, 30.0),
    "release_rate": "log",
    "distance_gain": "log",
    "tracking_distance": "log",
}
ZERO_START = 0.05  # start of a ``log`` key whose starting value is 0 (weight_speed)
OPTIMIZERS = ("adam", "adamw", "adabelief", "rmsprop", "sgd")
SELECTIONS = ("best-validation", "last")
ENCOUNTER_SETS = ("all", "avoidable")
DTYPES = ("float32", "float64")
# Upper limits of the counts, so that a typo (10**15 encounters) is refused before
# anything is allocated; far above any tuning run here (the default has 256 tests).
MAX_SCENARIOS = 10**6
MAX_STEPS = 10**6

DEFAULT_SOURCE = "<default tune>"


@functools.cache
def default_text() -> str:
    """The built-in default tuning file (package data ``config/defaults/tune.toml``)."""
    path = resources.files("ttavo_jax.config") / "defaults" / "tune.toml"
    return path.read_text(encoding="utf-8")


# --------------------------------------------------------------------------------------
# Parameter transforms.


@dataclasses.dataclass(frozen=True)
class Transform:
    """Map between a parameter value and its unconstrained raw value θ.

    Attributes:
        key: docs/method.md §4 name, or the planner's own parameter name.
        kind: ``"log"`` (p = start·e^θ) or ``"interval"`` (p = lo + (hi − lo)σ(θ)).
        start: the starting value (θ = 0 for ``log``).
        low, high: the interval (``interval`` only).
    """

    key: str
    kind: str
    start: float
    low: float = 0.0
    high: float = 0.0

    def raw0(self) -> float:
        """θ of the starting value."""
        if self.kind == "log":
            return 0.0
        frac = (self.start - self.low) / (self.high - self.low)
        return math.log(frac / (1.0 - frac))

    def value(self, raw: jax.Array) -> jax.Array:
        """The parameter value at θ = ``raw`` (any shape, same shape out)."""
        if self.kind == "log":
            return self.start * jnp.exp(raw)
        return self.low + (self.high - self.low) * jax.nn.sigmoid(raw)


def make_transforms(
    keys: Sequence[str],
    start: Mapping[str, float],
    bounds: Mapping[str, tuple[float, float]],
    rules: Mapping[str, str | tuple[float, float]] = TUNABLE,
) -> tuple[Transform, ...]:
    """Transforms of the tuned ``keys`` from their start values and bounds
    (``rules``: each key's default transform where ``bounds`` has none)."""
    out = []
    for key in keys:
        rule = bounds.get(key, rules[key])
        value = float(start[key])
        if rule == "log":
            out.append(Transform(key, "log", value if value > 0 else ZERO_START))
        else:
            lo, hi = rule
            out.append(Transform(key, "interval", value, float(lo), float(hi)))
    return tuple(out)


def params_from_raw(
    base: Params, transforms: Sequence[Transform], raw: jax.Array
) -> Params:
    """``base`` with the tuned keys replaced by their values at θ = ``raw`` (T,): §4
    keys as fields, a planner's own keys in ``params.planner``."""
    values, own = {}, dict(base.planner)
    for i, t in enumerate(transforms):
        value = t.value(raw[i]).astype(raw.dtype)
        if t.key in PARAM_KEYS:
            values[t.key] = value
        else:
            own[t.key] = value
    return base.replace(planner=own, **values)


def tuned_value(params: Params, key: str) -> jax.Array:
    """The value of a tuned key in ``params`` (a §4 field or a planner's own)."""
    return getattr(params, key) if key in PARAM_KEYS else params.planner[key]


def own_rule(spec: Any) -> str | tuple[float, float] | None:
    """The default transform of a planner's declared parameter (a ParamSpec): its
    bounds when both are finite, ``log`` for [0, ∞), None otherwise."""
    if math.isfinite(spec.lower) and math.isfinite(spec.upper):
        return (float(spec.lower), float(spec.upper))
    if spec.lower == 0 and spec.upper == math.inf:
        return "log"
    return None


# --------------------------------------------------------------------------------------
# The validated tuning configuration.


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """A validated tuning file (see the module docstring for the keys)."""

    name: str
    source: str
    tune: tuple[str, ...]
    steps: int
    optimizer: str
    learning_rate: float
    gradient_clip: float
    batch_size: int
    train_scenarios: int
    validation_scenarios: int
    validate_every: int
    test_scenarios: int
    seed: int
    validation_seed: int
    test_seed: int
    duration: float  # s
    dt: float  # s
    model: str
    dtype: str
    select: str
    generator: EncounterSpec
    planner: str
    config: Config
    start: tuple[tuple[str, float], ...]  # every traced docs/method.md §4 value
    planner_start: tuple[tuple[str, float], ...]  # the planner's own parameters
    static: tuple[tuple[str, Any], ...]  # the static docs/method.md §4 keys
    file_params: tuple[tuple[str, Any], ...]  # the [params] table as given
    bounds: tuple[tuple[str, tuple[float, float]], ...]
    temperatures: tuple[tuple[str, float], ...]
    objective: soft_rollout.Objective
    text: str  # the TOML source (tune.toml of the outputs)
    encounters: str = "all"  # "avoidable": train/validate on avoidable ones only
    rules: tuple[tuple[str, Any], ...] = ()  # default transforms of own tuned keys

    @property
    def n_steps(self) -> int:
        """Steps per run, K = round(duration / dt)."""
        return int(round(self.duration / self.dt))

    def transforms(self) -> tuple[Transform, ...]:
        return make_transforms(
            self.tune,
            self.start_values(),
            dict(self.bounds),
            {**TUNABLE, **dict(self.rules)},
        )

    def start_values(self) -> dict[str, float]:
        """Every start value by key: §4 and the planner's own."""
        return {**dict(self.start), **dict(self.planner_start)}

    def start_params(self, dtype: Any) -> Params:
        """The start point of the planner itself (what the hard evaluation runs)."""
        return Params.create(dtype, dict(self.planner_start), **dict(self.start))

    def soft_params(self, dtype: Any) -> Params:
        """The start point of the differentiated planner
        (:func:`differentiable_planner`): the relaxation's parameters (the
        ``[temperatures]``) or the planner's own ones in ``params.planner``."""
        relax = differentiable_planner(self.config)
        own = {**relax.defaults(), **dict(self.planner_start)}
        declared = {p.name for p in relax.params}
        own.update({k: v for k, v in self.temperatures if k in declared})
        return Params.create(dtype, own, **dict(self.start))

    def temps(self, dtype: Any) -> soft.Temperatures:
        return soft.Temperatures.create(dtype, **dict(self.temperatures))


def differentiable_planner(config: Config) -> Planner:
    """``config.planner`` if it is differentiable, else its relaxation (configured
    with ``config``); ValueError if it has neither (the file check reports it)."""
    planner = for_config(config)
    if not planner.differentiable:
        planner = planner.relaxation
        if planner is None:
            raise ValueError(f"planner {config.planner!r} is not differentiable")
        if planner.configure is not None:
            planner = planner.configure(config)
    return planner


_TOP_KEYS = (
    "tune",
    "generator",
    "params",
    "planner_params",
    "bounds",
    "temperatures",
    "objective",
)
_TUNE_KEYS = (
    "name",
    "tune",
    "steps",
    "optimizer",
    "learning_rate",
    "gradient_clip",
    "batch_size",
    "train_scenarios",
    "validation_scenarios",
    "validate_every",
    "test_scenarios",
    "seed",
    "validation_seed",
    "test_seed",
    "duration",
    "dt",
    "model",
    "dtype",
    "select",
    "encounters",
)


def _tuned_keys(file: str, keys: Any, own: Sequence[str] = ()) -> tuple[str, ...]:
    """The ``tune.tune`` list: §4 keys of :data:`TUNABLE` or ``own`` (the planner's
    declared parameters)."""
    if not isinstance(keys, list) or not keys:
        raise ConfigError(
            file, "tune.tune", "must be a non-empty array of parameter names"
        )
    allowed = (*TUNABLE, *own)
    for j, key in enumerate(keys):
        if not isinstance(key, str) or key not in allowed:
            raise ConfigError(
                file,
                f"tune.tune[{j}]",
                f"{key!r} is not tunable (choose from {', '.join(allowed)})",
            )
    if len(set(keys)) != len(keys):
        raise ConfigError(file, "tune.tune", "lists a parameter twice")
    return tuple(keys)


def _counts(file: str, t: Mapping[str, Any]) -> dict[str, int]:
    """Batch and encounter-set sizes of the ``[tune]`` table."""
    count = functools.partial(kit.integer, file, maximum=MAX_SCENARIOS)
    out = {
        "batch_size": count("tune.batch_size", t["batch_size"], 1),
        "train_scenarios": count("tune.train_scenarios", t["train_scenarios"], 1),
    }
    if out["train_scenarios"] < out["batch_size"]:
        raise ConfigError(
            file,
            "tune.train_scenarios",
            f"{out['train_scenarios']} is fewer than batch_size {out['batch_size']}",
        )
    out["validation_scenarios"] = count(
        "tune.validation_scenarios", t["validation_scenarios"], 0
    )
    out["validate_every"] = kit.integer(
        file, "tune.validate_every", t["validate_every"], 1
    )
    out["test_scenarios"] = count("tune.test_scenarios", t["test_scenarios"], 1)
    return out


def _seeds(file: str, t: Mapping[str, Any]) -> dict[str, int]:
    seeds = {k: kit.uint32(file, f"tune.{k}", t[k]) for k in _SEED_KEYS}
    if len(set(seeds.values())) != len(seeds):
        raise ConfigError(
            file, "tune.test_seed", "seed, validation_seed and test_seed must differ"
        )
    return seeds


_SEED_KEYS = ("seed", "validation_seed", "test_seed")


def _tune_table(file: str, raw: Any, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """The checked ``[tune]`` table (defaults filled in) as TuneConfig fields."""
    raw = kit.table(file, "tune", raw)
    kit.check_keys(file, "tune.", raw, optional=_TUNE_KEYS)
    t = {**defaults, **raw}
    out: dict[str, Any] = {
        "name": kit.name(file, "tune.name", t["name"]),
        "tune": t["tune"],  # checked against the planner (_own_keys)
        "steps": kit.integer(file, "tune.steps", t["steps"], 0, MAX_STEPS),
        "optimizer": kit.choice(file, "tune.optimizer", t["optimizer"], OPTIMIZERS),
        "learning_rate": kit.positive(file, "tune.learning_rate", t["learning_rate"]),
        "gradient_clip": kit.positive(file, "tune.gradient_clip", t["gradient_clip"]),
        **_counts(file, t),
        **_seeds(file, t),
    }
    out["duration"] = kit.positive(file, "tune.duration", t["duration"])
    out["dt"] = kit.positive(file, "tune.dt", t["dt"])
    kit.steps(
        file,
        "tune.duration",
        out["duration"],
        out["dt"],
        too_short=f"must be ≥ dt ({out['dt']:g} s)",
    )
    out["model"] = kit.choice(file, "tune.model", t["model"], MODELS)
    out["dtype"] = kit.choice(file, "tune.dtype", t["dtype"], DTYPES)
    out["select"] = kit.choice(file, "tune.select", t["select"], SELECTIONS)
    out["encounters"] = kit.choice(
        file, "tune.encounters", t.get("encounters", "all"), ENCOUNTER_SETS
    )
    return out


def _start_point(
    file: str, data: Mapping[str, Any], defaults: Mapping[str, Any], t: Mapping
) -> dict[str, Any]:
    """Generator and starting point, checked by the sweep file's rules (one shared
    validator): TuneConfig fields ``generator planner config start planner_start
    static file_params``."""
    params_table = kit.table(file, "params", data.get("params", {}))
    own_table = kit.table(file, "planner_params", data.get("planner_params", {}))
    for key in own_table:
        if key in params_table:
            raise ConfigError(
                file, f"planner_params.{key}", "also set in [params]: set it once"
            )
        if key in PARAM_KEYS or key in STATIC_KEYS or key in ("planner", "model"):
            raise ConfigError(
                file, f"planner_params.{key}", "a §4 parameter: put it in [params]"
            )
    generator = kit.table(file, "generator", data.get("generator", defaults))
    try:
        sweep = parse_sweep(
            {
                "sweep": {
                    "scenarios": 1,
                    "duration": t["duration"],
                    "dt": t["dt"],
                    "model": t["model"],
                },
                "generator": generator,
                "params": {**params_table, **own_table},
            },
            file,
        )
    except ConfigError as err:  # name the table the key came from
        name = err.key.removeprefix("params.")
        if err.key.startswith("params.") and name in own_table:
            raise ConfigError(err.file, f"planner_params.{name}", err.message) from None
        raise
    point = sweep.points[0]
    planner = load_planner(point.setting["planner"])
    if not planner.differentiable and planner.relaxation is None:
        raise ConfigError(
            file,
            "params.planner",
            f"planner {point.setting['planner']!r} is not differentiable "
            "(ttavo tune needs differentiable=True, docs/planners.md): vary its "
            "parameters with a sweep",
        )
    if "model" in params_table:
        raise ConfigError(file, "params.model", "set the model in [tune] model")
    return {
        "generator": sweep.generator,
        "planner": point.setting["planner"],
        "planner_obj": planner,
        "config": point.config(),
        "start": point.values,
        "planner_start": {**planner.defaults(), **dict(point.planner_params)},
        "static": {k: point.setting[k] for k in STATIC_KEYS},
        "file_params": {**params_table, **own_table},
    }


def _own_rules(
    file: str, keys: Sequence[str], planner: Planner, bounds_raw: Any
) -> dict[str, Any]:
    """Default transforms of the planner's own tuned keys (from their ParamSpecs)."""
    specs = {p.name: p for p in planner.params}
    given = bounds_raw if isinstance(bounds_raw, dict) else {}
    rules = {}
    for j, key in enumerate(keys):
        if key in TUNABLE:
            continue
        rule = own_rule(specs[key])
        if rule is None and key not in given:
            spec = specs[key]
            raise ConfigError(
                file,
                f"tune.tune[{j}]",
                f"{key!r} is declared in [{spec.lower:g}, {spec.upper:g}]: give "
                f"[bounds] {key} = [low, high]",
            )
        rules[key] = rule
    return rules


def _bounds(
    file: str,
    raw: Any,
    keys: Sequence[str],
    start: Mapping[str, float],
    rules: Mapping[str, Any] = TUNABLE,
    planner: Planner | None = None,
) -> dict[str, tuple[float, float]]:
    """The ``[bounds]`` table; every tuned interval key's start inside its bounds
    (a planner's own key: inside its declared bounds too)."""
    specs = {p.name: p for p in planner.params} if planner is not None else {}
    bounds: dict[str, tuple[float, float]] = {}
    for key, value in kit.table(file, "bounds", raw).items():
        where = f"bounds.{key}"
        if key not in TUNABLE and key not in specs:
            raise ConfigError(file, where, f"{key!r} is not tunable")
        if key not in keys:
            raise ConfigError(file, where, f"{key!r} is not in tune.tune")
        if not isinstance(value, list) or len(value) != 2:
            raise ConfigError(file, where, "must be a pair [low, high]")
        lo, hi = (kit.number(file, f"{where}[{j}]", v) for j, v in enumerate(value))
        if not lo < start[key] < hi:
            raise ConfigError(
                file,
                where,
                f"the start {start[key]:g} must lie inside ({lo:g}, {hi:g})",
            )
        if key in specs and not specs[key].lower <= lo < hi <= specs[key].upper:
            spec = specs[key]
            raise ConfigError(
                file,
                where,
                f"outside {key!r}'s declared bounds [{spec.lower:g}, {spec.upper:g}]",
            )
        if key in TUNABLE and (lo < 0 or (key == "release_threshold" and hi > 1)):
            raise ConfigError(
                file,
                where,
                "outside the parameter's valid range (docs/method.md §4)",
            )
        bounds[key] = (lo, hi)
    for key in keys:
        rule = bounds.get(key, rules[key])
        if rule != "log" and not rule[0] < start[key] < rule[1]:
            table = "params" if key in TUNABLE else "planner_params"
            raise ConfigError(
                file,
                f"{table}.{key}",
                f"start {start[key]:g} outside the default bounds {list(rule)}; "
                f"give [bounds] {key}",
            )
    return bounds


def _temperatures(file: str, raw: Any, defaults: Mapping) -> dict[str, float]:
    raw = kit.table(file, "temperatures", raw)
    names = [f.name for f in dataclasses.fields(soft.Temperatures)]
    kit.check_keys(file, "temperatures.", raw, optional=names)
    merged = {**defaults, **raw}
    return {k: kit.positive(file, f"temperatures.{k}", merged[k]) for k in names}


def _objective(file: str, raw: Any, defaults: Mapping) -> soft_rollout.Objective:
    raw = kit.table(file, "objective", raw)
    fields = [f.name for f in dataclasses.fields(soft_rollout.Objective)]
    kit.check_keys(file, "objective.", raw, optional=fields)
    merged = {**defaults, **raw}
    values = {}
    for k in fields:
        x = kit.number(file, f"objective.{k}", merged[k])
        if x < 0 or (k == "penalty_scale" and x == 0):
            op = ">" if k == "penalty_scale" else "≥"
            raise ConfigError(file, f"objective.{k}", f"must be {op} 0, got {x:g}")
        values[k] = x
    return soft_rollout.Objective(**values)


def toml_value(value: Any) -> str:
    """A TOML literal of a scalar or an array (floats keep their ``repr`` digits)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return json.dumps(str(value), ensure_ascii=False)


def dumps_tune(data: Mapping[str, Mapping[str, Any]]) -> str:
    """TOML text of a tuning mapping (top-level tables of scalars and arrays)."""
    blocks = []
    for name, table in data.items():
        rows = [f"[{name}]"] + [f"{k} = {toml_value(v)}" for k, v in table.items()]
        blocks.append("\n".join(rows))
    return "\n\n".join(blocks) + "\n"


def parse_tune(
    data: Mapping[str, Any],
    file: str | os.PathLike = "<tune>",
    text: str | None = None,
) -> TuneConfig:
    """Validate a tuning mapping (as ``tomllib`` returns it) into a TuneConfig.

    Keys left out take their value from :func:`default_text`.

    Args:
        data: the parsed TOML document.
        file: name used in error messages (and recorded as ``source``).
        text: the TOML source, written to the output folder as ``tune.toml``;
            None (or ""): :func:`dumps_tune` of ``data``.

    Raises:
        ConfigError: on the first problem (one line naming the file and the key).
    """
    file = str(file)
    defaults = kit.loads_toml(default_text(), DEFAULT_SOURCE)
    data = kit.table(file, "(document)", data)
    kit.check_keys(file, "", data, optional=_TOP_KEYS)
    t = _tune_table(file, data.get("tune", {}), defaults["tune"])
    start = _start_point(file, data, defaults["generator"], t)
    planner = start.pop("planner_obj")
    t["tune"] = _tuned_keys(file, t["tune"], [p.name for p in planner.params])
    rules = _own_rules(file, t["tune"], planner, data.get("bounds", {}))
    values = {**start["start"], **start["planner_start"]}
    bounds = _bounds(
        file,
        data.get("bounds", {}),
        t["tune"],
        values,
        {**TUNABLE, **rules},
        planner,
    )
    if "temperatures" in data and planner.differentiable:
        raise ConfigError(
            file,
            "temperatures",
            f"planner {start['planner']!r} is differentiable itself: the "
            "temperatures are those of TTA-VO's relaxation",
        )
    temps = _temperatures(file, data.get("temperatures", {}), defaults["temperatures"])
    objective = _objective(file, data.get("objective", {}), defaults["objective"])
    items = lambda m: tuple(m.items())  # noqa: E731
    return TuneConfig(
        source=file,
        **t,
        generator=start["generator"],
        planner=start["planner"],
        config=start["config"],
        start=items(start["start"]),
        planner_start=items(start["planner_start"]),
        static=items(start["static"]),
        file_params=items(start["file_params"]),
        bounds=items(bounds),
        temperatures=items(temps),
        objective=objective,
        text=text or dumps_tune(data),
        rules=items(rules),
    )


def load_tune(path: str | os.PathLike | None) -> TuneConfig:
    """Read and validate a tuning file (``None``: the built-in default).

    Raises:
        ConfigError: a missing or unreadable file, TOML syntax, or any bad key.
    """
    if path is None:
        text = default_text()
        return parse_tune(kit.loads_toml(text, DEFAULT_SOURCE), DEFAULT_SOURCE, text)
    data = kit.read_toml(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:  # it was just read: only a race gets here
        raise ConfigError(path, "(file)", err.strerror or str(err)) from None
    return parse_tune(data, path, text)
