"""Monte-Carlo safety sweeps: randomised encounters × parameter grids (``ttavo sweep``).

A sweep file (TOML, see the README and ``sweeps/*.toml``) names a scenario count, a
seed, the run length, the encounter generator's settings (:mod:`ttavo_jax.sim.encounters`)
and a parameter grid: one or more ``[[grid]]`` tables, each a Cartesian product over
SPEC §4 keys (traced or static), ``planner`` and ``model``. The sweep's parameter
points are the concatenation of those products.

Execution: the points are grouped by their static combination (``Config``, model);
each group compiles ONE function — ``jax.vmap`` of the rollout over (scenario,
parameter point) pairs — and runs it over fixed-size padded chunks of pairs, so the
chunk count never causes a recompilation. Every chunk's per-run metrics are written
atomically to ``DIR/chunks/``; ``--resume`` skips the chunks already there (a run
killed at any moment resumes to byte-identical results), and a stored hash of the
resolved sweep refuses to resume a different one.

Scale-out (:mod:`ttavo_jax.sim.sharding`): the chunks run in waves, one per local device
(``--devices``, default all), each device running the same compiled program, so the
results are byte-identical on 1 or N devices; with ``jax.distributed``
(``--coordinator`` … or the environment) each process computes its share of the chunks
into the same, shared DIR and process 0 merges them after a barrier. Neither count
enters the hash.

Outputs in DIR: ``sweep.json`` (the resolved sweep and its hash), ``results.csv`` (one
row per scenario × point), ``results.npz``, ``report.md`` with PNG figures
(:mod:`ttavo_jax.report`) and ``timing.json``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.sim import encounters, sharding
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES, EncounterSpec
from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.config.kit import ConfigError, read_toml
from ttavo_jax.config.params import check_param, check_params, load_params_file
from ttavo_jax.config.scenario import dumps_scenario
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sim.spec import PARAM_DEFAULTS, STATIC_DEFAULTS
from ttavo_jax.core.types import MODELS, PARAM_KEYS, PLANNERS, STATIC_KEYS, Config, Params

if TYPE_CHECKING:
    from ttavo_jax.report import ReportInputs

FORMAT_VERSION = 1
EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
DTYPES = ("float32", "float64")

# Column order of the point settings (planner and model first, then SPEC §4).
SETTING_KEYS = ("planner", "model") + STATIC_KEYS

# Short names of the SPEC §3 extensions in automatic point labels.
_EXTENSION_NAMES = {
    ("risk_screening", "domain"): "domain-risk",
    ("emergency", "max-clearance"): "max-clearance",
    ("tether_constraint", "soft"): "soft-tether",
    ("recovery_guard", True): "recovery-guard",
}

# Traces of the chunk function per static combination, and its compilations per
# (static combination, device): one trace per combination and one executable per
# device that runs its chunks, whatever the chunk count (tests count both).
TRACE_COUNTS: collections.Counter = collections.Counter()
COMPILE_COUNTS: collections.Counter = collections.Counter()


class SweepError(ConfigError):
    """A malformed sweep file or command line: ``str`` is ``<file>: <key>: <msg>``."""


# --------------------------------------------------------------------------------------
# The built-in default sweep (``ttavo sweep`` without a file); sweeps/default.toml is a
# copy of this text.

DEFAULT_SWEEP_TOML = """\
# The built-in default sweep of `ttavo sweep` (sweeps/default.toml is this text).
# The paper's three planner variants in the paper's configuration, and tta-vo with the
# SPEC §3 extensions all on and each alone, on the same mixed COLREGs encounters.

[sweep]
name = "default"
scenarios = 1000
seed = 0
duration = 120.0          # s
dt = 0.1                  # s, the paper's planning period
chunk_size = 1000         # (scenario, point) runs per compiled batch
capacity = 50             # evasion slots per compaction round (speed only)
dtype = "float32"

[generator]
encounter = "mix"         # per vessel: head-on | crossing-starboard | crossing-port |
                          # overtaking | overtaken
vessels = [1, 3]
length = [4.0, 30.0]      # m
beam_ratio = [2.5, 4.0]   # L/B
draft = [0.5, 3.0]        # m
miss_distance = [0.0, 30.0]   # m, |centre CPA distance| from the nominal track
cpa_time = [30.0, 80.0]   # s
start_distance = 40.0     # m

# The paper's three variants, paper parameters.
[[grid]]
planner = ["tta-vo", "planar-vo", "basic-vo"]

# tta-vo with every SPEC §3 extension on.
[[grid]]
label = "tta-vo+all"
planner = "tta-vo"
risk_screening = "domain"
emergency = "max-clearance"
tether_constraint = "soft"
recovery_guard = true
weight_speed = 0.5

# tta-vo with each extension alone.
[[grid]]
risk_screening = "domain"
[[grid]]
emergency = "max-clearance"
[[grid]]
tether_constraint = "soft"
[[grid]]
recovery_guard = true
[[grid]]
weight_speed = 0.5
"""


# --------------------------------------------------------------------------------------
# The resolved sweep.


@dataclasses.dataclass(frozen=True)
class Point:
    """One parameter point: static settings and traced values, fully resolved.

    Attributes:
        label: name in tables and figures.
        settings: (key, value) for ``planner``, ``model`` and every static SPEC §4 key.
        traced: (key, value) for every traced SPEC §4 key (:data:`PARAM_KEYS`).
    """

    label: str
    settings: tuple[tuple[str, Any], ...]
    traced: tuple[tuple[str, float], ...]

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
        return Params.create(dtype, **self.values)

    def file_params(self) -> dict[str, Any]:
        """The scenario file's ``[params]``: every key that differs from SPEC §4."""
        out: dict[str, Any] = {}
        s = self.setting
        for key in STATIC_KEYS:
            if s[key] != STATIC_DEFAULTS[key]:
                out[key] = s[key]
        for key, value in self.traced:
            if value != PARAM_DEFAULTS[key]:
                out[key] = value
        return out


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A validated sweep file.

    Attributes:
        name: sweep name (default output directory ``sweep_out/<name>``).
        source: the file it came from (for messages).
        scenarios: number of generated encounters.
        seed: PRNG seed; scenario i uses ``fold_in(key(seed), i)``.
        duration, dt: s, run length and planning period.
        chunk_size: (scenario, point) runs per compiled batch.
        capacity: evasion slots per compaction round of ``rollout_batch`` (speed
            only; the results do not depend on it).
        dtype: ``"float32"`` | ``"float64"``.
        generator: encounter generator settings.
        points: the parameter points, in grid order.
        swept: keys that take more than one value over the points.
    """

    name: str
    source: str
    scenarios: int
    seed: int
    duration: float
    dt: float
    chunk_size: int
    capacity: int
    dtype: str
    generator: EncounterSpec
    points: tuple[Point, ...]
    swept: tuple[str, ...]

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    def canonical(self) -> dict[str, Any]:
        """Everything that determines the results (the hash input)."""
        return {
            "format": FORMAT_VERSION,
            "scenarios": self.scenarios,
            "seed": self.seed,
            "duration": self.duration,
            "dt": self.dt,
            "n_steps": self.n_steps,
            "chunk_size": self.chunk_size,
            "capacity": self.capacity,
            "dtype": self.dtype,
            "generator": dataclasses.asdict(self.generator),
            "points": [
                {"label": p.label, "settings": p.setting, "traced": p.values}
                for p in self.points
            ],
        }

    @property
    def config_hash(self) -> str:
        text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def groups(self) -> list[tuple[tuple[Config, str], list[int]]]:
        """Static combinations in order of first appearance, with their points."""
        out: dict[tuple[Config, str], list[int]] = {}
        for j, p in enumerate(self.points):
            out.setdefault(p.group, []).append(j)
        return list(out.items())


# --------------------------------------------------------------------------------------
# Parsing and validation.

_TOP_KEYS = ("sweep", "generator", "params", "grid")
_SWEEP_REQUIRED = ("scenarios", "duration", "dt")
_SWEEP_OPTIONAL = ("name", "seed", "chunk_size", "capacity", "dtype", "model")
_RANGE_KEYS = {  # generator range keys: (lower bound, bound inclusive)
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
_SCALAR_KEYS = {  # generator scalar keys: lower bound (inclusive unless noted)
    "start_distance": 0.0,
    "course_spread_deg": 0.0,
    "surge_time_constant": 0.0,
    "heading_time_constant": 0.0,
    "yaw_rate_max": 0.0,
}
_POSITIVE_SCALARS = ("surge_time_constant", "heading_time_constant", "yaw_rate_max")
_INT_RANGE_KEYS = {"vessels": 1, "route_turns": 0}
_RANGE_UPPER = {"crossing_course_deg": 180.0, "turn_angle_deg": 180.0}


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
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SweepError(ctx, key, f"expected a number, got {_type_name(value)}")
    if not math.isfinite(value):
        raise SweepError(ctx, key, f"must be finite, got {value}")
    return float(value)


def _integer(ctx: str, key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SweepError(ctx, key, f"expected an integer, got {_type_name(value)}")
    if value < minimum:
        raise SweepError(ctx, key, f"must be ≥ {minimum}, got {value}")
    return int(value)


def _table(ctx: str, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SweepError(ctx, key, f"must be a table, got {_type_name(value)}")
    return value


def _check_keys(ctx, prefix, table, required=(), optional=()) -> None:
    for key in table:
        if key not in required and key not in optional:
            raise SweepError(ctx, f"{prefix}{key}", "unknown key")
    for key in required:
        if key not in table:
            raise SweepError(ctx, f"{prefix}{key}", "missing required key")


def _range(ctx: str, key: str, value: Any, lower: float, inclusive: bool):
    """A [low, high] pair (or one number: low = high) of finite numbers ≥ lower."""
    if isinstance(value, list):
        if len(value) != 2:
            raise SweepError(
                ctx, key, f"must be [low, high] or a number, got {len(value)} elements"
            )
        lo, hi = (_number(ctx, f"{key}[{j}]", v) for j, v in enumerate(value))
    else:
        lo = hi = _number(ctx, key, value)
    for j, x in enumerate((lo, hi)):
        if x < lower or (x == lower and not inclusive):
            op = "≥" if inclusive else ">"
            sub = f"{key}[{j}]" if isinstance(value, list) else key
            raise SweepError(ctx, sub, f"must be {op} {lower:g}, got {x:g}")
    if hi < lo:
        raise SweepError(ctx, key, f"low {lo:g} > high {hi:g}")
    return lo, hi


def _int_range(ctx: str, key: str, value: Any, lower: int) -> tuple[int, int]:
    if isinstance(value, list):
        if len(value) != 2:
            raise SweepError(
                ctx, key, f"must be [min, max] or an integer, got {len(value)} elements"
            )
        lo, hi = (_integer(ctx, f"{key}[{j}]", v, lower) for j, v in enumerate(value))
    else:
        lo = hi = _integer(ctx, key, value, lower)
    if hi < lo:
        raise SweepError(ctx, key, f"min {lo} > max {hi}")
    return lo, hi


def _parse_generator(ctx: str, table: Mapping[str, Any]) -> EncounterSpec:
    keys = ("encounter", *_RANGE_KEYS, *_SCALAR_KEYS, *_INT_RANGE_KEYS)
    _check_keys(ctx, "generator.", table, optional=keys)
    values: dict[str, Any] = {}
    if "encounter" in table:
        raw = table["encounter"]
        names = raw if isinstance(raw, list) else [raw]
        allowed = (*ENCOUNTER_TYPES, "mix")
        if not names:
            raise SweepError(ctx, "generator.encounter", "must name at least one type")
        types: list[str] = []
        for j, name in enumerate(names):
            key = "generator.encounter" + (f"[{j}]" if isinstance(raw, list) else "")
            if not isinstance(name, str):
                raise SweepError(ctx, key, f"expected a string, got {_type_name(name)}")
            if name not in allowed:
                raise SweepError(
                    ctx, key, f"must be one of {' | '.join(allowed)}, got {name!r}"
                )
            for t in ENCOUNTER_TYPES if name == "mix" else (name,):
                if t not in types:
                    types.append(t)
        values["encounter"] = tuple(types)
    for key, (lower, inclusive) in _RANGE_KEYS.items():
        if key in table:
            values[key] = _range(ctx, f"generator.{key}", table[key], lower, inclusive)
            upper = _RANGE_UPPER.get(key)
            if upper is not None and values[key][1] > upper:
                raise SweepError(
                    ctx,
                    f"generator.{key}",
                    f"must be ≤ {upper:g}, got {values[key][1]:g}",
                )
    for key, lower in _SCALAR_KEYS.items():
        if key in table:
            x = _number(ctx, f"generator.{key}", table[key])
            if x < lower or (key in _POSITIVE_SCALARS and x <= 0):
                op = ">" if key in _POSITIVE_SCALARS else "≥"
                raise SweepError(
                    ctx, f"generator.{key}", f"must be {op} {lower:g}, got {x:g}"
                )
            values[key] = x
    for key, lower in _INT_RANGE_KEYS.items():
        if key in table:
            values[key] = _int_range(ctx, f"generator.{key}", table[key], lower)
    if values.get("vessels", (1, 1))[1] > 16:
        raise SweepError(ctx, "generator.vessels", "at most 16 vessel slots")
    if values.get("route_turns", (0, 0))[1] > 16:
        raise SweepError(ctx, "generator.route_turns", "at most 16 turns")
    return EncounterSpec(**values)


def _choice(ctx: str, key: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str):
        raise SweepError(ctx, key, f"expected a string, got {_type_name(value)}")
    if value not in choices:
        raise SweepError(
            ctx, key, f"must be one of {' | '.join(choices)}, got {value!r}"
        )
    return value


def _setting_value(ctx: str, prefix: str, name: str, value: Any) -> Any:
    """Validate one grid / params value (SPEC §4 key, ``planner`` or ``model``)."""
    if name == "planner":
        return _choice(ctx, f"{prefix}{name}", value, PLANNERS)
    if name == "model":
        return _choice(ctx, f"{prefix}{name}", value, MODELS)
    if name not in PARAM_KEYS and name not in STATIC_KEYS:
        raise SweepError(
            ctx, f"{prefix}{name}", "unknown key (not a SPEC §4 parameter)"
        )
    try:
        return check_param(ctx, name, value, prefix=prefix)
    except ConfigError as err:
        raise SweepError(err.file, err.key, err.message) from None


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _auto_label(settings: dict[str, Any], base: dict[str, Any]) -> str:
    """``planner`` plus what differs from the sweep's base point."""
    parts = [str(settings["planner"])]
    for key in SETTING_KEYS[1:] + PARAM_KEYS:
        value = settings[key]
        if value == base[key]:
            continue
        parts.append(
            _EXTENSION_NAMES.get((key, value), f"{key}={_format_value(value)}")
        )
    return "+".join(parts)


def parse_sweep(
    data: Mapping[str, Any],
    file: str | os.PathLike = "<sweep>",
    params_file: str | os.PathLike | None = None,
) -> Sweep:
    """Validate a sweep mapping (as ``tomllib`` returns it) into a :class:`Sweep`.

    Args:
        data: the parsed TOML document.
        file: name used in error messages.
        params_file: optional ``--params`` file; its ``[params]`` override the sweep
            file's ``[params]`` (grid values still win).

    Raises:
        SweepError: on the first problem found (one line naming file and key).
    """
    ctx = str(file)
    _check_keys(ctx, "", data, ("sweep",), _TOP_KEYS[1:])
    sw = _table(ctx, "sweep", data["sweep"])
    _check_keys(ctx, "sweep.", sw, _SWEEP_REQUIRED, _SWEEP_OPTIONAL)
    name = sw.get("name", Path(ctx).stem if ctx != "<sweep>" else "sweep")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise SweepError(ctx, "sweep.name", "must be a non-empty string without '/'")
    scenarios = _integer(ctx, "sweep.scenarios", sw["scenarios"], 1)
    seed = _integer(ctx, "sweep.seed", sw.get("seed", 0), 0)
    if seed >= 2**32:
        raise SweepError(ctx, "sweep.seed", "must be < 2**32")
    duration = _number(ctx, "sweep.duration", sw["duration"])
    dt = _number(ctx, "sweep.dt", sw["dt"])
    if dt <= 0:
        raise SweepError(ctx, "sweep.dt", f"must be > 0, got {dt:g}")
    if duration <= 0 or round(duration / dt) < 1:
        raise SweepError(
            ctx, "sweep.duration", f"must be ≥ dt ({dt:g} s), got {duration:g}"
        )
    chunk_size = _integer(ctx, "sweep.chunk_size", sw.get("chunk_size", 256), 1)
    capacity = _integer(ctx, "sweep.capacity", sw.get("capacity", chunk_size), 1)
    capacity = min(capacity, chunk_size)
    dtype = _choice(ctx, "sweep.dtype", sw.get("dtype", "float32"), DTYPES)
    model = _choice(ctx, "sweep.model", sw.get("model", "kinematic"), MODELS)

    generator = _parse_generator(
        ctx, _table(ctx, "generator", data.get("generator", {}))
    )

    # Base point: SPEC §4 defaults < [params] < --params file.
    base: dict[str, Any] = {
        "planner": "tta-vo",
        "model": model,
        **STATIC_DEFAULTS,
        **PARAM_DEFAULTS,
    }
    sources: dict[str, str] = {"": ctx}
    params = _table(ctx, "params", data.get("params", {}))
    for key, value in params.items():
        base[key] = _setting_value(ctx, "params.", key, value)
        sources[key] = ctx
    if params_file is not None:
        for key, value in load_params_file(params_file).items():
            base[key] = value
            sources[key] = str(params_file)

    raw_grid = data.get("grid", [{}])
    if isinstance(raw_grid, dict):
        raw_grid = [raw_grid]
    if not isinstance(raw_grid, list) or not all(isinstance(g, dict) for g in raw_grid):
        raise SweepError(
            ctx, "grid", "must be a table or an array of tables ([[grid]])"
        )
    if not raw_grid:
        raw_grid = [{}]

    points: list[Point] = []
    seen: set[tuple] = set()
    for g, table in enumerate(raw_grid):
        prefix = f"grid[{g}]." if len(raw_grid) > 1 else "grid."
        label = table.get("label")
        if label is not None and (not isinstance(label, str) or not label):
            raise SweepError(ctx, f"{prefix}label", "must be a non-empty string")
        axes: list[tuple[str, list[Any]]] = []
        for key, raw in table.items():
            if key == "label":
                continue
            values = raw if isinstance(raw, list) else [raw]
            if not values:
                raise SweepError(ctx, f"{prefix}{key}", "must list at least one value")
            checked = []
            for j, v in enumerate(values):
                sub = (
                    f"{prefix}{key}[{j}]" if isinstance(raw, list) else f"{prefix}{key}"
                )
                try:
                    checked.append(_setting_value(ctx, "", key, v))
                except ConfigError as err:
                    raise SweepError(ctx, sub, err.message) from None
            axes.append((key, checked))
        combos = list(itertools.product(*(v for _, v in axes)))
        grid_keys = {k for k, _ in axes}
        for combo in combos:
            resolved = dict(base)
            resolved.update(dict(zip((k for k, _ in axes), combo, strict=True)))
            try:  # cross-parameter checks (speed range, L0 vs the deepest HROV…)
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
                raise SweepError(err.file, key, err.message) from None
            settings = tuple((k, resolved[k]) for k in SETTING_KEYS)
            traced = tuple((k, float(resolved[k])) for k in PARAM_KEYS)
            identity = (settings, traced)
            if identity in seen:
                continue
            seen.add(identity)
            auto = _auto_label(resolved, base)
            if label is None:
                text = auto
            elif len(combos) == 1:
                text = label
            else:
                varying = [k for k, v in axes if len(v) > 1]
                text = (
                    label
                    + "("
                    + ",".join(f"{k}={_format_value(resolved[k])}" for k in varying)
                    + ")"
                )
            points.append(Point(text, settings, traced))
    labels = [p.label for p in points]
    for j, text in enumerate(labels):
        if labels.count(text) > 1:  # disambiguate equal labels
            points[j] = dataclasses.replace(points[j], label=f"{text}#{j}")

    swept = tuple(
        k
        for k in SETTING_KEYS + PARAM_KEYS
        if len({(p.setting | p.values)[k] for p in points}) > 1
    )
    return Sweep(
        name=name,
        source=ctx,
        scenarios=scenarios,
        seed=seed,
        duration=duration,
        dt=dt,
        chunk_size=chunk_size,
        capacity=capacity,
        dtype=dtype,
        generator=generator,
        points=tuple(points),
        swept=swept,
    )


def load_sweep(
    path: str | os.PathLike | None, params_file: str | os.PathLike | None = None
) -> Sweep:
    """Read and validate a sweep file (``None``: the built-in default sweep)."""
    if path is None:
        import tomllib

        return parse_sweep(
            tomllib.loads(DEFAULT_SWEEP_TOML), "<default sweep>", params_file
        )
    try:
        data = read_toml(path)
    except ConfigError as err:
        raise SweepError(err.file, err.key, err.message) from None
    return parse_sweep(data, path, params_file)


# --------------------------------------------------------------------------------------
# Execution.


def _dtype(sweep: Sweep):
    if sweep.dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    return jnp.dtype(sweep.dtype)


def generate_scenarios(sweep: Sweep, indices: Any = None):
    """Host pytrees (Scenario, EncounterInfo) of the sweep's scenarios ``indices``."""
    if indices is None:
        indices = np.arange(sweep.scenarios)
    return encounters.generate_batch(
        sweep.generator, sweep.seed, indices, sweep.duration, sweep.dt, _dtype(sweep)
    )


def chunk_function(config: Config, model: str, n_steps: int, capacity: int):
    """A fresh jitted function: (params batch, scenario batch) → per-run metrics.

    Row b of both batches is one (scenario, point) run (``rollout_batch``); every
    call with the same batch size reuses one compilation. ``config`` must already
    carry its heading window (``rollout.windowed``) so that nothing is sized from
    traced values. ``TRACE_COUNTS[(config, model)]`` counts the traces.
    """

    def run(params: Params, scenarios):
        TRACE_COUNTS[(config, model)] += 1
        _, m = rollout_batch(config, params, scenarios, n_steps, model, False, capacity)
        out = run_metrics_dict(m)
        out["window_overflow_steps"] = m.window_overflow_steps
        return out

    return jax.jit(run)


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _take(tree: Any, index: np.ndarray) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _chunk_path(out: Path, group: int, chunk: int) -> Path:
    return out / "chunks" / f"chunk-{group:02d}-{chunk:05d}.npz"


def _read_chunk(path: Path, point: np.ndarray, scen: np.ndarray) -> dict | None:
    """A stored chunk's metrics, or None if it is missing or does not match."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError):
        return None
    if not (
        np.array_equal(data.get("point"), point)
        and np.array_equal(data.get("scenario"), scen)
    ):
        return None
    return data


def _manifest(sweep: Sweep) -> dict[str, Any]:
    return {
        "config_hash": sweep.config_hash,
        "name": sweep.name,
        "source": sweep.source,
        "sweep": sweep.canonical(),
    }


def prepare_output(sweep: Sweep, out: Path, resume: bool) -> None:
    """Create DIR and its manifest, or check the stored hash when resuming.

    Raises:
        SweepError: DIR holds a different sweep (hash mismatch), or holds a sweep and
            ``resume`` is False, or DIR cannot be created.
    """
    manifest = out / "sweep.json"
    if manifest.exists():
        try:
            stored = json.loads(manifest.read_text())
            stored_hash = stored["config_hash"]
        except (OSError, ValueError, KeyError, TypeError):
            raise SweepError(
                str(manifest), "config_hash", "unreadable manifest"
            ) from None
        if not resume:
            raise SweepError(
                str(out),
                "--out",
                "already holds a sweep (sweep.json); pass --resume to continue it or "
                "choose another --out",
            )
        if stored_hash != sweep.config_hash:
            raise SweepError(
                str(manifest),
                "config_hash",
                f"the stored sweep has hash {stored_hash} but {sweep.source} resolves "
                f"to {sweep.config_hash}: refusing to resume a different configuration "
                "(use another --out)",
            )
        return
    if out.exists() and not out.is_dir():
        raise SweepError(str(out), "--out", "exists and is not a directory")
    try:
        (out / "chunks").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepError(str(out), "--out", err.strerror or str(err)) from None
    text = json.dumps(_manifest(sweep), indent=1, sort_keys=True) + "\n"
    atomic_write(manifest, text.encode())


@dataclasses.dataclass
class SweepResult:
    """Per-run metrics, (n_points, n_scenarios) each, and the generated scenarios."""

    sweep: Sweep
    metrics: dict[str, np.ndarray]
    scenarios: Any
    info: Any
    timing: dict[str, Any]


def _mesh(devices: int | None):
    try:
        return sharding.device_mesh(devices)
    except ValueError as err:
        local = jax.local_devices()
        raise SweepError(
            "command line",
            "--devices",
            f"{err} ({len(local)} local {local[0].platform} device(s))",
        ) from None


def _describe(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _prepare_processes(sweep: Sweep, out: Path, resume: bool) -> None:
    """:func:`prepare_output` on process 0; the others check they see its DIR.

    All processes agree before going on: a problem on any of them stops all of them
    (SweepError here, :class:`sharding.DistributedError` on the others).
    """
    pid, n_proc = jax.process_index(), jax.process_count()
    token = ""
    if pid == 0:
        try:
            prepare_output(sweep, out, resume)
            token = f"{os.getpid()}-{time.time_ns()}"
            text = json.dumps({"token": token, "num_processes": n_proc}) + "\n"
            atomic_write(out / "processes.json", text.encode())
        except BaseException as err:
            sharding.fail("prepare", str(err))
            raise
    token = sharding.barrier("prepare", token or "ok")[0]
    problem = None
    if pid != 0:
        try:
            stored = json.loads((out / "processes.json").read_text())["token"]
            manifest = json.loads((out / "sweep.json").read_text())["config_hash"]
        except (OSError, ValueError, KeyError, TypeError):
            stored = manifest = None
        if stored != token:
            problem = SweepError(
                str(out),
                "--out",
                f"process {pid} does not see the directory process 0 prepared "
                "(processes.json missing or from another run): every process needs "
                "DIR on one shared filesystem",
            )
        elif manifest != sweep.config_hash:
            problem = SweepError(
                str(out / "sweep.json"),
                "config_hash",
                f"process 0 stored hash {manifest} but process {pid} resolves "
                f"{sweep.source} to {sweep.config_hash}: every process must run the "
                "same sweep file and --params",
            )
    if problem is not None:
        sharding.fail("shared", str(problem))
        raise problem
    sharding.barrier("shared")


def _plan(sweep: Sweep) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """Every chunk: (group index, chunk index, point indices, scenario indices)."""
    n_scen, batch = sweep.scenarios, sweep.chunk_size
    plan = []
    for g, (_, members) in enumerate(sweep.groups()):
        point_idx = np.repeat(np.asarray(members, np.int32), n_scen)
        scen_idx = np.tile(np.arange(n_scen, dtype=np.int32), len(members))
        for c in range(math.ceil(len(point_idx) / batch)):
            sl = slice(c * batch, (c + 1) * batch)
            plan.append((g, c, point_idx[sl], scen_idx[sl]))
    return plan


def run_sweep(
    sweep: Sweep,
    out: str | os.PathLike,
    resume: bool = False,
    progress: bool = True,
    write_outputs: bool = True,
    devices: int | None = None,
) -> SweepResult | None:
    """Run (or resume) a sweep into directory ``out``.

    The chunks run in waves, one chunk per local device at a time
    (:func:`sharding.run_waves`, :func:`_run_chunks`); every device runs the same
    compiled program on chunks of the same size, so the results do not depend on the
    device count. In a
    multi-process run (``jax.distributed`` initialized, :mod:`ttavo_jax.sim.sharding`)
    each process computes its share of the chunks (:func:`sharding.my_chunks`) into
    ``out/chunks/`` (``out`` must be on a filesystem shared by all processes); after
    a barrier process 0 merges every chunk and writes the outputs, the others return
    None.

    Args:
        sweep: the validated sweep.
        out: output directory.
        resume: continue a sweep already in ``out`` (its hash must match).
        progress: show a tqdm progress bar on stderr.
        write_outputs: write results.csv/npz, the report and timing.json at the end.
        devices: local devices to use (default: all).
    """
    out = Path(out)
    mesh_devices = list(_mesh(devices).devices.flat)
    pid, n_proc = jax.process_index(), jax.process_count()
    if n_proc == 1:
        prepare_output(sweep, out, resume)
    else:
        _prepare_processes(sweep, out, resume)
    bar = None
    try:
        dtype = _dtype(sweep)
        t_start = time.perf_counter()
        scen, info = generate_scenarios(sweep)
        plan = _plan(sweep)
        # This process's share of the fixed plan: the same whatever is stored already,
        # so processes that look at DIR at different moments agree on it.
        mine = [plan[i] for i in sharding.my_chunks(len(plan))]
        stored = {}
        for g, c, p, s in mine if resume else ():
            data = _read_chunk(_chunk_path(out, g, c), p, s)
            if data is not None:
                stored[(g, c)] = data
        done = sum(len(data["point"]) for data in stored.values())
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=sum(len(p) for _, _, p, _ in mine),
                initial=done,
                unit="scen",
                desc=sweep.name + (f" [process {pid}/{n_proc}]" if n_proc > 1 else ""),
                file=sys.stderr,
                dynamic_ncols=True,
                smoothing=0.1,
            )
        timing: dict[str, Any] = {
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "device": str(mesh_devices[0]),
            "devices": [str(d) for d in mesh_devices],
            "process_id": pid,
            "num_processes": n_proc,
            "cpu_count": os.cpu_count(),
            "load_average": _load_average(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "dtype": sweep.dtype,
            "chunk_size": sweep.chunk_size,
            "capacity": sweep.capacity,
            "n_steps": sweep.n_steps,
            "runs_stored": done,
            "groups": [],
        }
        results: dict[tuple[int, int], dict] = dict(stored)
        params_all = _stack([p.params(dtype) for p in sweep.points])
        todo = [(g, c, p, s) for g, c, p, s in mine if (g, c) not in stored]
        timing["groups"] = _run_chunks(
            sweep, out, todo, mesh_devices, (params_all, scen), results, bar
        )
        timing["compute_s"] = round(time.perf_counter() - t_start, 3)
        if n_proc > 1 and pid != 0:
            text = json.dumps(timing, indent=1) + "\n"
            atomic_write(out / "chunks" / f"timing-process-{pid}.json", text.encode())
    except BaseException as err:
        sharding.fail("done", _describe(err))  # the other processes stop waiting
        raise
    finally:
        if bar is not None:
            bar.close()
    sharding.barrier("done")  # every process has written its share
    if pid != 0:
        return None
    if n_proc > 1:
        timing["processes"] = _merge_processes(out, plan, results, n_proc)

    metrics = _assemble(sweep, plan, results)
    overflow = int(np.sum(metrics.get("window_overflow_steps", 0)))
    if overflow:
        print(
            f"warning: {overflow} planner step(s) had a heading window too small "
            "for their parameters (results there are not exact)",
            file=sys.stderr,
        )
    timing["total_s"] = round(time.perf_counter() - t_start, 3)
    result = SweepResult(sweep, metrics, scen, info, timing)
    if write_outputs:
        write_results(result, out)
    return result


def _run_chunks(
    sweep: Sweep,
    out: Path,
    todo: Sequence[tuple[int, int, np.ndarray, np.ndarray]],
    devices: Sequence[Any],
    host: tuple[Params, Any],
    results: dict[tuple[int, int], dict],
    bar: Any,
) -> list[dict[str, Any]]:
    """Run chunks ``todo`` (plan order) in waves over ``devices``; timing per group.

    A wave takes the next chunk for each device, whatever their groups (a sweep of
    many one-chunk groups still fills every device). Each chunk file is written
    atomically as soon as its wave is done and its metrics stored in ``results``.
    A group's function is traced once and compiled once per device that gets one of
    its chunks, before the wave that first needs it is dispatched. A group's
    ``run_s`` is the wall time of the waves that ran its chunks, shared equally by a
    wave's chunks (compilations excluded).
    """
    params_all, scen = host
    batch = sweep.chunk_size
    groups = sweep.groups()
    fns: dict[int, Any] = {}  # group → (windowed config, jitted chunk function)
    compiled: dict[tuple[int, Any], Any] = {}
    stats: dict[int, dict[str, Any]] = {}

    def inputs(i: int) -> tuple:
        _, _, p, s = todo[i]
        pad = batch - len(p)
        p_pad = np.concatenate([p, np.repeat(p[-1:], pad)])
        s_pad = np.concatenate([s, np.repeat(s[-1:], pad)])
        return _take(params_all, p_pad), _take(scen, s_pad)

    def executable(i: int, device: Any):
        g = todo[i][0]
        if (g, device) not in compiled:
            t0 = time.perf_counter()
            if g not in fns:
                (config, model), members = groups[g]
                # One heading window for the whole group (the widest any point
                # needs), so the group compiles once whatever its traced values.
                config = windowed(config, _take(params_all, np.asarray(members)))
                fn = chunk_function(config, model, sweep.n_steps, sweep.capacity)
                fns[g] = (config, fn, TRACE_COUNTS[(config, model)])
                stats[g] = {"compile_s": 0.0, "run_s": 0.0, "runs": 0, "chunks": 0}
            config, fn, _ = fns[g]
            placement = jax.sharding.SingleDeviceSharding(device)
            shapes = jax.tree.map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=placement),
                inputs(i),
            )
            compiled[(g, device)] = fn.lower(*shapes).compile()
            COMPILE_COUNTS[(config, groups[g][0][1], str(device))] += 1
            dt = time.perf_counter() - t0
            stats[g]["compile_s"] += dt
        return compiled[(g, device)]

    def write(i: int, metrics: Any) -> None:
        g, c, p, s = todo[i]
        data = {k: np.asarray(v)[: len(p)] for k, v in metrics.items()}
        data["point"] = p
        data["scenario"] = s
        atomic_write(_chunk_path(out, g, c), _npz_bytes(data))
        results[(g, c)] = data
        stats[g]["runs"] += len(p)
        stats[g]["chunks"] += 1
        if bar is not None:
            bar.set_postfix_str(sweep.points[int(p[0])].label, refresh=False)
            bar.update(len(p))

    def wave_done(wave: list[int], seconds: float) -> None:
        # The wave's wall time (its compilations came before), shared by its chunks.
        for i in wave:
            stats[todo[i][0]]["run_s"] += seconds / len(wave)

    mesh = sharding.device_mesh(max(1, min(len(devices), len(todo))))
    sharding.run_waves(
        executable, inputs, range(len(todo)), mesh, write, per_chunk=True,
        on_wave=wave_done,
    )  # fmt: skip
    entries = []
    for g in sorted(stats):
        (config, model), members = groups[g]
        windowed_config, _, traces_before = fns[g]
        st = stats[g]
        run_s = st["run_s"]
        entries.append(
            {
                "config": dataclasses.asdict(config),
                "model": model,
                "points": [sweep.points[j].label for j in members],
                "chunks": st["chunks"],
                "traces": TRACE_COUNTS[(windowed_config, model)] - traces_before,
                "compilations": sum(1 for gg, _ in compiled if gg == g),
                "compile_s": round(st["compile_s"], 3),
                "run_s": round(run_s, 3),
                "runs": st["runs"],
                "runs_per_s": round(st["runs"] / run_s, 3) if run_s else None,
                "scenario_steps_per_s": round(st["runs"] * sweep.n_steps / run_s, 1)
                if run_s
                else None,
            }
        )
    return entries


def _merge_processes(out: Path, plan, results: dict, n_proc: int) -> list[Any]:
    """Read the other processes' chunks into ``results``; return their timings."""
    missing = []
    for g, c, p, s in plan:
        if (g, c) not in results:
            data = _read_chunk(_chunk_path(out, g, c), p, s)
            if data is None:
                missing.append(_chunk_path(out, g, c).name)
            else:
                results[(g, c)] = data
    if missing:
        raise SweepError(
            str(out / "chunks"),
            "--out",
            f"{len(missing)} chunk file(s) missing or unreadable after every process "
            f"finished (first: {missing[0]}): is DIR on a shared filesystem?",
        )
    timings = []
    for p in range(1, n_proc):
        try:
            path = out / "chunks" / f"timing-process-{p}.json"
            timings.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            timings.append(None)
    return timings


def _assemble(sweep: Sweep, plan, results) -> dict[str, np.ndarray]:
    n_p, n_s = len(sweep.points), sweep.scenarios
    out: dict[str, np.ndarray] = {}
    for g, c, p, s in plan:
        data = results[(g, c)]
        for key, value in data.items():
            if key in ("point", "scenario"):
                continue
            if key not in out:
                fill = False if value.dtype == bool else 0
                out[key] = np.full((n_p, n_s), fill, value.dtype)
            out[key][p, s] = value
    return out


# --------------------------------------------------------------------------------------
# Results: CSV, npz, report.


def _fmt(value: Any, digits: int) -> str:
    """Deterministic text of one cell (NaN → empty; floats with ``digits``)."""
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        x = float(value)
        if math.isnan(x):
            return ""
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return f"{x:.{digits}g}"
    return str(value)


def _csv_cell(text: str) -> str:
    if any(c in text for c in ',"\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


# Traced parameter columns are prefixed: ``tether_length_max`` is both a parameter
# (L_max) and a metric (the largest L reached).
PARAM_COLUMN_PREFIX = "param_"

METRIC_COLUMNS = (
    "safe",
    "d_bd_min",
    "m_tet_min",
    "tether_length_max",
    "release_time",
    "emergency_steps",
    "hull_clearance_min",
    "tracking_error_mean",
    "tracking_error_max",
)


def failure_mode(d_bd_min: np.ndarray, m_tet_min: np.ndarray) -> np.ndarray:
    """'' (safe) | 'domain' (d_bd,min ≤ 0) | 'tether' (m_tet,min ≤ 0) | 'both'."""
    dom = ~(d_bd_min > 0)
    tet = ~(m_tet_min > 0)
    return np.where(
        dom & tet, "both", np.where(dom, "domain", np.where(tet, "tether", ""))
    )


def scenario_table(sweep: Sweep, info: Any) -> dict[str, np.ndarray]:
    """Per-scenario generated parameters (S rows), keyed by CSV column name."""
    n = sweep.generator.slots
    cols: dict[str, np.ndarray] = {
        "scenario": np.arange(sweep.scenarios),
        "encounter": np.asarray(
            [ENCOUNTER_TYPES[t] for t in np.asarray(info.vessel_type)[:, 0]]
        ),
        "n_vessels": np.asarray(info.n_vessels),
        "route_turns": np.asarray(info.route_turns),
        "hrov_depth": np.asarray(info.hrov_depth),
        "hrov_speed": np.asarray(info.hrov_speed),
        "current_x": np.asarray(info.current)[:, 0],
        "current_y": np.asarray(info.current)[:, 1],
        "noise_position_std": np.asarray(info.noise_std)[:, 0],
        "noise_velocity_std": np.asarray(info.noise_std)[:, 1],
        "noise_seed": np.asarray(info.noise_seed),
    }
    vt = np.asarray(info.vessel_type)
    for i in range(n):
        j = i + 1
        cols[f"type_{j}"] = np.asarray(
            [ENCOUNTER_TYPES[t] if t >= 0 else "" for t in vt[:, i]]
        )
        for field in (
            "length",
            "beam",
            "draft",
            "speed",
            "heading_deg",
            "course_rel_deg",
            "miss_distance",
            "cpa_time",
        ):
            cols[f"{field}_{j}"] = np.asarray(getattr(info, field))[:, i]
    return cols


def critical_vessel(metrics: Mapping[str, np.ndarray], n_slots: int) -> np.ndarray:
    """(P, S) int, 1-based slot of the vessel with the smallest d_bd,min."""
    per = np.stack([metrics[f"d_bd_min_{i + 1}"] for i in range(n_slots)], -1)
    return np.argmin(per, axis=-1) + 1


def results_columns(result: SweepResult) -> tuple[list[str], list[list[str]]]:
    """CSV header and rows (point-major: every scenario of point 0, then point 1…)."""
    sweep, m = result.sweep, result.metrics
    digits = 17 if sweep.dtype == "float64" else 9
    scen_cols = scenario_table(sweep, result.info)
    n_slots = sweep.generator.slots
    critical = critical_vessel(m, n_slots)
    vt = np.asarray(result.info.vessel_type)
    failure = failure_mode(m["d_bd_min"], m["m_tet_min"])
    header = (
        ["point", "label", *SETTING_KEYS]
        + list(scen_cols)
        + list(METRIC_COLUMNS)
        + [f"d_bd_min_{i + 1}" for i in range(n_slots)]
        + ["critical_vessel", "critical_type", "failure"]
        + [PARAM_COLUMN_PREFIX + k for k in PARAM_KEYS]
    )
    rows: list[list[str]] = []
    scen_text = {k: [_fmt(v, digits) for v in col] for k, col in scen_cols.items()}
    for j, point in enumerate(sweep.points):
        setting = point.setting
        head = [str(j), point.label] + [_fmt_setting(setting[k]) for k in SETTING_KEYS]
        tail = [repr(v) for _, v in point.traced]
        for s in range(sweep.scenarios):
            n_active = int(result.info.n_vessels[s])
            metric_cells = [_fmt(m[k][j, s], digits) for k in METRIC_COLUMNS]
            per = [
                _fmt(m[f"d_bd_min_{i + 1}"][j, s], digits) if i < n_active else ""
                for i in range(n_slots)
            ]
            cv = int(critical[j, s])
            rows.append(
                head
                + [scen_text[k][s] for k in scen_cols]
                + metric_cells
                + per
                + [str(cv), ENCOUNTER_TYPES[vt[s, cv - 1]], str(failure[j, s])]
                + tail
            )
    return header, rows


def _fmt_setting(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def csv_text(result: SweepResult) -> str:
    header, rows = results_columns(result)
    lines = [",".join(_csv_cell(h) for h in header)]
    lines += [",".join(_csv_cell(c) for c in row) for row in rows]
    return "\n".join(lines) + "\n"


def write_results(result: SweepResult, out: Path) -> None:
    """results.csv, results.npz, report.md + figures, timing.json (all atomic)."""
    from ttavo_jax import report

    sweep = result.sweep
    atomic_write(out / "results.csv", csv_text(result).encode())
    arrays: dict[str, np.ndarray] = {
        f"metric_{k}": v for k, v in sorted(result.metrics.items())
    }
    for k, v in scenario_table(sweep, result.info).items():
        arrays[f"scenario_{k}"] = np.asarray(v)
    obs = result.scenarios.obstacles
    arrays["obs_position"] = np.asarray(obs.position)
    arrays["obs_velocity"] = np.asarray(obs.velocity)
    arrays["route"] = np.asarray(result.scenarios.route)
    arrays["route_count"] = np.asarray(result.scenarios.route_count)
    arrays["points"] = np.asarray(
        json.dumps([{"label": p.label, **p.setting, **p.values} for p in sweep.points])
    )
    arrays["sweep"] = np.asarray(json.dumps(sweep.canonical(), sort_keys=True))
    atomic_write(out / "results.npz", _npz_bytes(arrays))
    report.write_report(out, report_inputs(result))
    # timing.json keeps one entry per session (a resumed sweep appends one).
    sessions = []
    try:
        sessions = json.loads((out / "timing.json").read_text())["sessions"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    text = json.dumps({"sessions": [*sessions, result.timing]}, indent=1) + "\n"
    atomic_write(out / "timing.json", text.encode())


def report_inputs(result: SweepResult) -> ReportInputs:
    from ttavo_jax import report

    sweep = result.sweep
    m = result.metrics
    vt = np.asarray(result.info.vessel_type)
    critical = critical_vessel(m, sweep.generator.slots)
    return report.ReportInputs(
        name=sweep.name,
        n_scenarios=sweep.scenarios,
        duration=sweep.duration,
        dt=sweep.dt,
        labels=[p.label for p in sweep.points],
        settings=[p.setting | p.values for p in sweep.points],
        swept=list(sweep.swept),
        safe=np.asarray(m["safe"], bool),
        d_bd_min=np.asarray(m["d_bd_min"], float),
        m_tet_min=np.asarray(m["m_tet_min"], float),
        emergency_steps=np.asarray(m["emergency_steps"], int),
        release_time=np.asarray(m["release_time"], float),
        tracking_error_mean=np.asarray(m["tracking_error_mean"], float),
        hull_clearance_min=np.asarray(m["hull_clearance_min"], float),
        encounter=[ENCOUNTER_TYPES[t] for t in vt[:, 0]],
        critical_type=np.asarray(
            [
                [ENCOUNTER_TYPES[vt[s, c - 1]] for s, c in enumerate(row)]
                for row in critical
            ]
        ),
        n_vessels=np.asarray(result.info.n_vessels),
        source=sweep.source,
    )


# --------------------------------------------------------------------------------------
# Export of one generated scenario to a scenario file.


def export_scenario(sweep: Sweep, index: int, point: int = 0) -> str:
    """Scenario-file text of scenario ``index`` with the settings of point ``point``.

    ``ttavo simulate`` of it reproduces that run's metrics exactly (same dtype).
    """
    if not 0 <= index < sweep.scenarios:
        raise SweepError(
            "command line",
            "--export",
            f"scenario index must be in 0..{sweep.scenarios - 1}, got {index}",
        )
    if not 0 <= point < len(sweep.points):
        raise SweepError(
            "command line",
            "--point",
            f"point index must be in 0..{len(sweep.points) - 1}, got {point}",
        )
    scen, info = generate_scenarios(sweep, [index])
    p = sweep.points[point]
    spec = encounters.scenario_spec(
        encounters.take(scen, 0),
        encounters.take(info, 0),
        sweep.duration,
        planner=p.setting["planner"],
        model=p.model,
        params=p.file_params(),
    )
    types = encounters.type_names(np.asarray(info.vessel_type)[0])
    head = (
        f"# Exported from sweep {sweep.name!r} ({sweep.source}, hash "
        f"{sweep.config_hash}):\n# scenario {index} (seed {sweep.seed}), point "
        f"{point} ({p.label}); vessels: {', '.join(t for t in types if t)}.\n"
    )
    return head + dumps_scenario(spec)


# --------------------------------------------------------------------------------------
# Command line.


class _Parser(argparse.ArgumentParser):
    """argparse whose errors raise SweepError (one line, exit 2) instead of exiting."""

    def error(self, message: str):
        key = "(arguments)"
        if message.startswith("argument "):
            key, _, message = message[len("argument ") :].partition(": ")
        raise SweepError("command line", key, f"{message} (see `{self.prog} --help`)")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="ttavo sweep",
        description="Monte-Carlo safety sweep: randomised COLREGs encounters × a "
        "parameter grid. Without SWEEP.toml, runs the built-in default sweep.",
    )
    p.add_argument("sweep", nargs="?", metavar="SWEEP.toml", help="sweep file")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="output directory (default sweep_out/<name>); with --export, the scenario "
        "file to write (default: stdout)",
    )
    p.add_argument(
        "--params",
        metavar="PARAMS.toml",
        help="[params] applied to every point (over the sweep's [params])",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue the sweep already in DIR"
    )
    p.add_argument(
        "--export",
        type=int,
        metavar="INDEX",
        help="write generated scenario INDEX as a scenario file instead of running",
    )
    p.add_argument(
        "--point",
        default="0",
        metavar="P",
        help="with --export: parameter point (index or label, default 0)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    scale = p.add_argument_group(
        "devices and processes",
        "Results are byte-identical whatever the device and process counts (which do "
        "not enter the config hash: a sweep may be resumed with other counts). A "
        "multi-process run needs DIR on a filesystem shared by every process; "
        "process 0 writes the merged results.",
    )
    scale.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help="local devices that run chunks concurrently (default: all)",
    )
    scale.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="multi-process run: address of process 0's jax.distributed coordinator "
        "(or TTAVO_COORDINATOR; JAX_COORDINATOR_ADDRESS, Slurm steps and Open MPI "
        "jobs are detected without it)",
    )
    scale.add_argument(
        "--num-processes",
        type=int,
        metavar="P",
        help="with --coordinator: number of processes (or TTAVO_NUM_PROCESSES)",
    )
    scale.add_argument(
        "--process-id",
        type=int,
        metavar="I",
        help="with --coordinator: this process's index 0..P-1 (or TTAVO_PROCESS_ID)",
    )
    return p


def _start_processes(args: argparse.Namespace) -> None:
    """``jax.distributed`` from the flags / environment (before any computation)."""
    try:
        sharding.initialize_distributed(
            args.coordinator, args.num_processes, args.process_id
        )
    except ValueError as err:
        key, _, message = str(err).partition(": ")
        where = "command line" if key.startswith("--") else "environment"
        raise SweepError(where, key, message) from None


def _point_index(sweep: Sweep, text: str) -> int:
    labels = [p.label for p in sweep.points]
    if text in labels:
        return labels.index(text)
    try:
        return int(text)
    except ValueError:
        raise SweepError(
            "command line", "--point", f"no point labelled {text!r} (see sweep.json)"
        ) from None


def cli_main(argv: Sequence[str] | None = None) -> int:
    """``ttavo sweep [SWEEP.toml] [--out DIR] [--params P.toml] [--resume]
    [--export INDEX [--point P]] [--devices N] [--coordinator HOST:PORT
    --num-processes P --process-id I]``; returns the exit code (2 on bad input, 1
    when another process or ``jax.distributed`` failed)."""
    parser = _parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        sweep = load_sweep(args.sweep, args.params)
        if args.export is not None:
            if args.resume:
                raise SweepError("command line", "--resume", "not with --export")
            text = export_scenario(sweep, args.export, _point_index(sweep, args.point))
            if args.out:
                try:
                    atomic_write(args.out, text.encode())
                except OSError as err:
                    raise SweepError(
                        args.out, "--out", err.strerror or str(err)
                    ) from None
                print(f"scenario {args.export} written to {args.out}", file=sys.stderr)
            else:
                sys.stdout.write(text)
            return EXIT_OK
        if args.devices is not None and args.devices < 1:
            raise SweepError(
                "command line", "--devices", f"must be ≥ 1, got {args.devices}"
            )
        # The sweep is validated (pure Python, no JAX computation so far): start the
        # multi-process runtime before anything touches a device.
        _start_processes(args)
        out = Path(args.out) if args.out else Path("sweep_out") / sweep.name
        result = run_sweep(
            sweep,
            out,
            resume=args.resume,
            progress=not args.no_progress,
            devices=args.devices,
        )
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except sharding.DistributedError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_FAILURE
    if result is None:
        print(
            f"sweep {sweep.name!r}: process {jax.process_index()} of "
            f"{jax.process_count()} done; process 0 writes the results in {out}/",
            file=sys.stderr,
        )
        return EXIT_OK
    t = result.timing
    rate = [g["runs_per_s"] for g in t["groups"] if g["runs_per_s"]]
    print(
        f"sweep {sweep.name!r}: {len(sweep.points)} point(s) × {sweep.scenarios} "
        f"scenario(s), {sweep.n_steps} steps each, {t['total_s']:.1f} s"
        + (f" ({min(rate):.1f}–{max(rate):.1f} runs/s)" if rate else "")
        + (
            f" on {t['num_processes']} process(es) × {len(t['devices'])} device(s)"
            if t["num_processes"] > 1 or len(t["devices"]) > 1
            else ""
        )
        + f"; results in {out}/",
        file=sys.stderr,
    )
    return EXIT_OK
