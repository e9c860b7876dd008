"""Gradient-based tuning of the planner's parameters with optax (``ttavo tune``).

The hard planner has no useful gradient, so the tuning differentiates the soft
relaxation of :mod:`ttavo_jax.core.soft` (``soft.batch_objective``) through closed-loop
rollouts of randomised encounters (:mod:`ttavo_jax.sim.encounters`), and judges the
result with the HARD planner (``rollout.rollout_batch``) on held-out encounters.

A tuning file (TOML; the built-in default is :data:`DEFAULT_TUNE_TOML`, copied in
``sweeps/tune_default.toml``) has these tables, every key optional:

* ``[tune]``: ``name``, ``tune`` (the parameters to optimise, SPEC §4 keys among
  :data:`TUNABLE`), ``steps``, ``optimizer`` (adam | adamw | sgd | …),
  ``learning_rate``, ``gradient_clip``, ``batch_size``, ``train_scenarios``,
  ``validation_scenarios``, ``validate_every``, ``test_scenarios``, ``seed`` /
  ``validation_seed`` / ``test_seed`` (the three encounter sets are drawn from
  different seeds, so they are disjoint), ``duration``, ``dt``, ``model``, ``dtype``,
  ``select`` (``best-validation`` | ``last``);
* ``[generator]``: encounter generator settings, as in a sweep file;
* ``[params]``: the starting point — SPEC §4 keys (static ones too: the planner
  variant and extensions under which the tuning runs) and ``planner``;
* ``[bounds]``: ``key = [low, high]``, optimise that key inside (low, high);
* ``[temperatures]``: :class:`ttavo_jax.core.soft.Temperatures`;
* ``[objective]``: :class:`ttavo_jax.core.soft.Objective`.

Parameters stay valid because Adam works on unconstrained raw values θ:
``log`` keys are p = p₀·e^θ (relative steps; keys whose start is 0 start at
:data:`ZERO_START`), ``interval`` keys p = lo + (hi − lo)·σ(θ).

Outputs in DIR: ``log.csv`` (one row per iteration), ``params.toml`` (a ``[params]``
table that ``ttavo simulate --params`` and ``ttavo sweep --params`` accept, plus a
``[tune]`` metadata table they ignore), ``evaluation.md`` and ``evaluation.json``
(hard planner, start vs tuned, on the test encounters), ``tune.toml`` (the resolved
configuration).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import io
import json
import math
import os
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ttavo_jax.sim import encounters
from ttavo_jax.core import soft
from ttavo_jax.sim.encounters import EncounterSpec
from ttavo_jax.report import mcnemar_exact, wilson_interval
from ttavo_jax.sim.rollout import windowed
from ttavo_jax.config.kit import ConfigError, read_toml
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sweep import chunk_function, parse_sweep
from ttavo_jax.core.types import MODELS, STATIC_KEYS, Config, Params

EXIT_OK, EXIT_USAGE = 0, 2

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
DTYPES = ("float32", "float64")

DEFAULT_TUNE_TOML = """\
# The built-in default of `ttavo tune` (sweeps/tune_default.toml is this text).
# Tunes the selection weights w1, w2, w3, the release threshold and the VO horizon of
# tta-vo (paper configuration, SPEC §3 extensions off) on short mixed COLREGs
# encounters; about 5-6 minutes on 2 CPU cores.

[tune]
name = "default"
tune = ["weight_tracking", "weight_smoothness", "weight_speed", "release_threshold",
        "horizon"]
steps = 30
optimizer = "adam"
learning_rate = 0.1       # in raw (unconstrained) units: ~10 % relative per step
gradient_clip = 1.0       # global norm of the raw gradient
batch_size = 16           # encounters per gradient step
train_scenarios = 64      # training set (seed), cycled in batches
validation_scenarios = 32 # soft objective, for choosing the iterate (validation_seed)
validate_every = 5
test_scenarios = 256      # hard-planner evaluation, start vs tuned (test_seed)
seed = 0
validation_seed = 1
test_seed = 2
duration = 60.0           # s
dt = 0.1                  # s
model = "kinematic"
dtype = "float32"
select = "best-validation"

[generator]
encounter = "mix"
vessels = [1, 3]
length = [4.0, 30.0]
beam_ratio = [2.5, 4.0]
draft = [0.5, 3.0]
miss_distance = [0.0, 30.0]
cpa_time = [15.0, 40.0]   # s, within the 60 s runs
start_distance = 30.0     # m

[params]                  # the starting point: the paper's defaults (SPEC §4)

[temperatures]            # soft relaxation (ttavo_jax.core.soft.Temperatures)
clearance = 0.075         # m
cost = 0.006              # (m/s)² per unit weight
risk = 0.3                # m
release = 0.075           # m
tether = 0.015            # m/s

[objective]               # ttavo_jax.core.soft.Objective
tracking = 0.02           # per m²
tether = 1.0              # per m
domain = 1.0              # per m
hull = 2.0                # per m
smoothness = 0.1          # per (m/s²)²
penalty_scale = 0.5       # m
tracking_target = 1.0     # m
"""


class TuneError(ConfigError):
    """A malformed tuning file or command line: ``<file>: <key>: <message>``."""


# --------------------------------------------------------------------------------------
# Parameter transforms.


@dataclasses.dataclass(frozen=True)
class Transform:
    """Map between a parameter value and its unconstrained raw value θ.

    Attributes:
        key: SPEC §4 name.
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
        if self.kind == "log":
            return self.start * jnp.exp(raw)
        return self.low + (self.high - self.low) * jax.nn.sigmoid(raw)


def make_transforms(
    keys: Sequence[str],
    start: Mapping[str, float],
    bounds: Mapping[str, tuple[float, float]],
) -> tuple[Transform, ...]:
    """Transforms of the tuned ``keys`` from their start values and bounds."""
    out = []
    for key in keys:
        rule = bounds.get(key, TUNABLE[key])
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
    """``base`` with the tuned keys replaced by their values at θ = ``raw`` (T,)."""
    values = {
        t.key: t.value(raw[i]).astype(raw.dtype) for i, t in enumerate(transforms)
    }
    return base.replace(**values)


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
    duration: float
    dt: float
    model: str
    dtype: str
    select: str
    generator: EncounterSpec
    planner: str
    config: Config
    start: tuple[tuple[str, float], ...]  # every traced SPEC §4 value
    static: tuple[tuple[str, Any], ...]  # the static SPEC §4 keys
    file_params: tuple[tuple[str, Any], ...]  # the [params] table as given
    bounds: tuple[tuple[str, tuple[float, float]], ...]
    temperatures: tuple[tuple[str, float], ...]
    objective: soft.Objective
    text: str  # the TOML source

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    def transforms(self) -> tuple[Transform, ...]:
        return make_transforms(self.tune, dict(self.start), dict(self.bounds))

    def start_params(self, dtype: Any) -> Params:
        return Params.create(dtype, **dict(self.start))

    def temps(self, dtype: Any) -> soft.Temperatures:
        return soft.Temperatures.create(dtype, **dict(self.temperatures))


_TUNE_KEYS = {
    "name": str,
    "tune": list,
    "steps": int,
    "optimizer": str,
    "learning_rate": float,
    "gradient_clip": float,
    "batch_size": int,
    "train_scenarios": int,
    "validation_scenarios": int,
    "validate_every": int,
    "test_scenarios": int,
    "seed": int,
    "validation_seed": int,
    "test_seed": int,
    "duration": float,
    "dt": float,
    "model": str,
    "dtype": str,
    "select": str,
}
_TOP_KEYS = ("tune", "generator", "params", "bounds", "temperatures", "objective")


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    return {
        int: "an integer",
        float: "a float",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def _number(ctx: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TuneError(ctx, key, f"expected a number, got {_type_name(value)}")
    if not math.isfinite(value):
        raise TuneError(ctx, key, f"must be finite, got {value}")
    return float(value)


def _positive(ctx: str, key: str, value: Any) -> float:
    x = _number(ctx, key, value)
    if x <= 0:
        raise TuneError(ctx, key, f"must be > 0, got {x:g}")
    return x


def _integer(ctx: str, key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TuneError(ctx, key, f"expected an integer, got {_type_name(value)}")
    if value < minimum:
        raise TuneError(ctx, key, f"must be ≥ {minimum}, got {value}")
    return int(value)


def _choice(ctx: str, key: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str):
        raise TuneError(ctx, key, f"expected a string, got {_type_name(value)}")
    if value not in choices:
        raise TuneError(
            ctx, key, f"must be one of {' | '.join(choices)}, got {value!r}"
        )
    return value


def _table(ctx: str, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise TuneError(ctx, key, f"must be a table, got {_type_name(value)}")
    return value


def _unknown(ctx: str, prefix: str, table: Mapping[str, Any], known) -> None:
    for key in table:
        if key not in known:
            raise TuneError(ctx, f"{prefix}{key}", "unknown key")


def parse_tune(
    data: Mapping[str, Any], file: str = "<tune>", text: str = ""
) -> TuneConfig:
    """Validate a tuning mapping (as ``tomllib`` returns it) into a TuneConfig.

    Raises:
        TuneError: on the first problem (one line naming the file and the key).
    """
    ctx = str(file)
    defaults = tomllib.loads(DEFAULT_TUNE_TOML)
    data = _table(ctx, "(document)", data)
    _unknown(ctx, "", data, _TOP_KEYS)
    tune_raw = _table(ctx, "tune", data.get("tune", {}))
    _unknown(ctx, "tune.", tune_raw, _TUNE_KEYS)
    t = {**defaults["tune"], **tune_raw}

    name = t["name"]
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise TuneError(ctx, "tune.name", "must be a non-empty string without '/'")
    keys = t["tune"]
    if not isinstance(keys, list) or not keys:
        raise TuneError(
            ctx, "tune.tune", "must be a non-empty array of parameter names"
        )
    for j, key in enumerate(keys):
        if not isinstance(key, str) or key not in TUNABLE:
            raise TuneError(
                ctx,
                f"tune.tune[{j}]",
                f"{key!r} is not tunable (choose from {', '.join(TUNABLE)})",
            )
    if len(set(keys)) != len(keys):
        raise TuneError(ctx, "tune.tune", "lists a parameter twice")
    steps = _integer(ctx, "tune.steps", t["steps"], 0)
    optimizer = _choice(ctx, "tune.optimizer", t["optimizer"], OPTIMIZERS)
    lr = _positive(ctx, "tune.learning_rate", t["learning_rate"])
    clip = _positive(ctx, "tune.gradient_clip", t["gradient_clip"])
    batch = _integer(ctx, "tune.batch_size", t["batch_size"], 1)
    n_train = _integer(ctx, "tune.train_scenarios", t["train_scenarios"], 1)
    if n_train < batch:
        raise TuneError(
            ctx, "tune.train_scenarios", f"{n_train} is fewer than batch_size {batch}"
        )
    n_val = _integer(ctx, "tune.validation_scenarios", t["validation_scenarios"], 0)
    every = _integer(ctx, "tune.validate_every", t["validate_every"], 1)
    n_test = _integer(ctx, "tune.test_scenarios", t["test_scenarios"], 1)
    seeds = {}
    for key in ("seed", "validation_seed", "test_seed"):
        seeds[key] = _integer(ctx, f"tune.{key}", t[key], 0)
        if seeds[key] >= 2**32:
            raise TuneError(ctx, f"tune.{key}", "must be < 2**32")
    if len(set(seeds.values())) != 3:
        raise TuneError(
            ctx, "tune.test_seed", "seed, validation_seed and test_seed must differ"
        )
    duration = _positive(ctx, "tune.duration", t["duration"])
    dt = _positive(ctx, "tune.dt", t["dt"])
    if round(duration / dt) < 1:
        raise TuneError(ctx, "tune.duration", f"must be ≥ dt ({dt:g} s)")
    model = _choice(ctx, "tune.model", t["model"], MODELS)
    dtype = _choice(ctx, "tune.dtype", t["dtype"], DTYPES)
    select = _choice(ctx, "tune.select", t["select"], SELECTIONS)

    # Generator and starting point: the sweep file's rules (one shared validator).
    generator = data.get("generator", defaults["generator"])
    params_table = _table(ctx, "params", data.get("params", {}))
    sweep = parse_sweep(
        {
            "sweep": {"scenarios": 1, "duration": duration, "dt": dt, "model": model},
            "generator": _table(ctx, "generator", generator),
            "params": params_table,
        },
        ctx,
    )
    point = sweep.points[0]
    if "model" in params_table:
        raise TuneError(ctx, "params.model", "set the model in [tune] model")
    start = point.values
    static = {k: point.setting[k] for k in STATIC_KEYS}

    bounds_raw = _table(ctx, "bounds", data.get("bounds", {}))
    bounds: dict[str, tuple[float, float]] = {}
    for key, value in bounds_raw.items():
        where = f"bounds.{key}"
        if key not in TUNABLE:
            raise TuneError(ctx, where, f"{key!r} is not tunable")
        if key not in keys:
            raise TuneError(ctx, where, f"{key!r} is not in tune.tune")
        if not isinstance(value, list) or len(value) != 2:
            raise TuneError(ctx, where, "must be a pair [low, high]")
        lo, hi = (_number(ctx, f"{where}[{j}]", v) for j, v in enumerate(value))
        if not lo < start[key] < hi:
            raise TuneError(
                ctx, where, f"the start {start[key]:g} must lie inside ({lo:g}, {hi:g})"
            )
        if lo < 0 or (key == "release_threshold" and hi > 1):
            raise TuneError(
                ctx, where, "outside the parameter's valid range (SPEC §4, §7)"
            )
        bounds[key] = (lo, hi)
    for key in keys:
        rule = bounds.get(key, TUNABLE[key])
        if rule != "log" and not rule[0] < start[key] < rule[1]:
            raise TuneError(
                ctx,
                f"params.{key}",
                f"start {start[key]:g} outside the default bounds {list(rule)}; "
                f"give [bounds] {key}",
            )

    temps_raw = _table(ctx, "temperatures", data.get("temperatures", {}))
    names = [f.name for f in dataclasses.fields(soft.Temperatures)]
    _unknown(ctx, "temperatures.", temps_raw, names)
    temps = {**defaults["temperatures"], **temps_raw}
    temps = {k: _positive(ctx, f"temperatures.{k}", temps[k]) for k in names}

    obj_raw = _table(ctx, "objective", data.get("objective", {}))
    fields = [f.name for f in dataclasses.fields(soft.Objective)]
    _unknown(ctx, "objective.", obj_raw, fields)
    obj = {**defaults["objective"], **obj_raw}
    values = {}
    for k in fields:
        x = _number(ctx, f"objective.{k}", obj[k])
        if x < 0 or (k == "penalty_scale" and x == 0):
            raise TuneError(
                ctx,
                f"objective.{k}",
                f"must be {'>' if k == 'penalty_scale' else '≥'} 0, got {x:g}",
            )
        values[k] = x

    return TuneConfig(
        name=name,
        source=ctx,
        tune=tuple(keys),
        steps=steps,
        optimizer=optimizer,
        learning_rate=lr,
        gradient_clip=clip,
        batch_size=batch,
        train_scenarios=n_train,
        validation_scenarios=n_val,
        validate_every=every,
        test_scenarios=n_test,
        seed=seeds["seed"],
        validation_seed=seeds["validation_seed"],
        test_seed=seeds["test_seed"],
        duration=duration,
        dt=dt,
        model=model,
        dtype=dtype,
        select=select,
        generator=sweep.generator,
        planner=point.setting["planner"],
        config=point.config(),
        start=tuple(start.items()),
        static=tuple(static.items()),
        file_params=tuple(params_table.items()),
        bounds=tuple(bounds.items()),
        temperatures=tuple(temps.items()),
        objective=soft.Objective(**values),
        text=text,
    )


def load_tune(path: str | os.PathLike | None) -> TuneConfig:
    """Read and validate a tuning file (``None``: the built-in default)."""
    if path is None:
        return parse_tune(
            tomllib.loads(DEFAULT_TUNE_TOML), "<default tune>", DEFAULT_TUNE_TOML
        )
    try:
        data = read_toml(path)
        text = Path(path).read_text(encoding="utf-8")
    except ConfigError as err:
        raise TuneError(err.file, err.key, err.message) from None
    try:
        return parse_tune(data, str(path), text)
    except TuneError:
        raise
    except ConfigError as err:  # from the shared sweep validator
        raise TuneError(err.file, err.key, err.message) from None


# --------------------------------------------------------------------------------------
# Running.


def _dtype(cfg: TuneConfig):
    if cfg.dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    return jnp.dtype(cfg.dtype)


def make_optimizer(cfg: TuneConfig) -> optax.GradientTransformation:
    """``clip_by_global_norm`` of the raw gradient, then the chosen optax optimizer."""
    inner = getattr(optax, cfg.optimizer)(cfg.learning_rate)
    return optax.chain(optax.clip_by_global_norm(cfg.gradient_clip), inner)


def encounter_batch(cfg: TuneConfig, seed: int, n: int, dtype):
    """(Scenario, EncounterInfo) host pytrees of encounters 0..n−1 of ``seed``."""
    return encounters.generate_batch(
        cfg.generator, seed, np.arange(n), cfg.duration, cfg.dt, dtype
    )


_STATIC = ("config", "transforms", "n_steps", "model", "objective")


@functools.partial(jax.jit, static_argnames=_STATIC)
def raw_objective(
    config: Config,
    transforms: tuple[Transform, ...],
    base: Params,
    raw: jax.Array,
    temps: soft.Temperatures,
    scenarios: Any,
    n_steps: int,
    model: str,
    objective: soft.Objective,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Soft objective (mean over ``scenarios``) at raw values θ = ``raw`` (T,).

    ``base`` holds the untuned parameters; the tuned ones come from ``raw`` through
    ``transforms``. Returns (mean J, per-scenario diagnostics).
    """
    params = params_from_raw(base, transforms, raw)
    return soft.batch_objective(
        config, params, temps, scenarios, n_steps, model, objective
    )


objective_and_grad = jax.jit(
    jax.value_and_grad(raw_objective.__wrapped__, argnums=3, has_aux=True),
    static_argnames=_STATIC,
)
objective_and_grad.__doc__ = """((mean J, diagnostics), dJ/dθ): :func:`raw_objective`
and its gradient with respect to ``raw`` (one compilation per static set)."""


def _take(tree: Any, index: Any) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def rounded(x: float, digits: int = 6) -> float:
    """``x`` to ``digits`` significant digits (what params.toml holds)."""
    return float(f"{x:.{digits}g}")


@dataclasses.dataclass
class TuneResult:
    """What a tuning run produced."""

    config: TuneConfig
    log: list[dict[str, Any]]
    start: dict[str, float]  # tuned keys at the start
    tuned: dict[str, float]  # tuned keys, chosen iterate (rounded as written)
    chosen_iteration: int
    evaluation: dict[str, Any]
    timing: dict[str, float]


def run_tuning(
    cfg: TuneConfig, out: str | os.PathLike, verbose: bool = True
) -> TuneResult:
    """Tune, evaluate with the hard planner, and write the outputs into ``out``."""
    out = Path(out)
    _prepare_output(out)
    say = print if verbose else (lambda *a, **k: None)
    dtype = _dtype(cfg)
    t_all = time.perf_counter()
    timing: dict[str, float] = {}

    base = cfg.start_params(dtype)
    config = windowed(cfg.config, base)
    temps = cfg.temps(dtype)
    transforms = cfg.transforms()
    raw = jnp.asarray([t.raw0() for t in transforms], dtype)
    n_steps = cfg.n_steps

    train, _ = encounter_batch(cfg, cfg.seed, cfg.train_scenarios, dtype)
    val = None
    if cfg.validation_scenarios:
        val, _ = encounter_batch(
            cfg, cfg.validation_seed, cfg.validation_scenarios, dtype
        )

    static = (n_steps, cfg.model, cfg.objective)

    def grad_fn(raw, scen):
        return objective_and_grad(config, transforms, base, raw, temps, scen, *static)

    def value_fn(raw, scen):
        return raw_objective(config, transforms, base, raw, temps, scen, *static)

    optimizer = make_optimizer(cfg)
    opt_state = optimizer.init(raw)
    n_batches = cfg.train_scenarios // cfg.batch_size
    perm = np.random.default_rng(cfg.seed).permutation(cfg.train_scenarios)

    def validate(raw) -> float:
        total, count = 0.0, 0
        for start in range(0, cfg.validation_scenarios, cfg.batch_size):
            idx = np.arange(
                start, min(start + cfg.batch_size, cfg.validation_scenarios)
            )
            pad = np.concatenate([idx, np.repeat(idx[-1:], cfg.batch_size - len(idx))])
            _, info = value_fn(raw, _take(val, pad))
            per = np.asarray(sum(info[k] for k in soft.TERMS))[: len(idx)]
            total += float(per.sum())
            count += len(idx)
        return total / count

    def values_of(raw) -> dict[str, float]:
        p = params_from_raw(base, transforms, raw)
        return {t.key: float(getattr(p, t.key)) for t in transforms}

    say(
        f"ttavo tune {cfg.name!r}: {', '.join(cfg.tune)}; {cfg.steps} {cfg.optimizer} "
        f"steps (lr {cfg.learning_rate:g}), batches of {cfg.batch_size} of "
        f"{cfg.train_scenarios} training encounters × {n_steps} steps; "
        f"planner {cfg.planner}, {cfg.model}, {cfg.dtype}"
    )
    log: list[dict[str, Any]] = []
    candidates: list[tuple[float, int, np.ndarray]] = []  # (validation, it, raw)
    compile_s = 0.0
    for it in range(cfg.steps + 1):
        t0 = time.perf_counter()
        b = it % n_batches
        scen = _take(train, perm[b * cfg.batch_size : (b + 1) * cfg.batch_size])
        row: dict[str, Any] = {"iteration": it, "batch": b}
        row.update(values_of(raw))
        last = it == cfg.steps
        if not last:
            (value, info), grad = grad_fn(raw, scen)
            value, grad = float(value), np.asarray(grad)
            row["objective"] = value
            row["grad_norm"] = float(np.linalg.norm(grad))
            for k in soft.TERMS:
                row[k] = float(np.mean(info[k]))
            row["expected_emergency_steps"] = float(np.mean(info["emergency"]))
        validation = None
        if val is not None and (it % cfg.validate_every == 0 or last):
            validation = validate(raw)
            candidates.append((validation, it, np.asarray(raw)))
        row["validation"] = validation
        if not last:
            # A non-finite gradient (it should not happen) skips the step, logged.
            row["skipped"] = int(
                not np.all(np.isfinite(grad)) or not math.isfinite(value)
            )
            if not row["skipped"]:
                updates, opt_state = optimizer.update(jnp.asarray(grad), opt_state, raw)
                raw = optax.apply_updates(raw, updates)
        row["wall_s"] = time.perf_counter() - t0
        if it == 0:
            compile_s = row["wall_s"]
        log.append(row)
        _write_log(out / "log.csv", log, cfg)
        text = "  ".join(f"{_short(k)} {_fmt(row[k])}" for k in cfg.tune)
        obj = (
            f"J {row['objective']:.4f}  |g| {row['grad_norm']:.3g}"
            if not last
            else "final"
        )
        vtxt = f"  val {validation:.4f}" if validation is not None else ""
        say(
            f"iter {it:3d}/{cfg.steps}  {obj}{vtxt}  {text}  [{row['wall_s']:.1f} s]",
            flush=True,
        )
    timing["tuning_s"] = time.perf_counter() - t_all
    timing["first_iteration_s"] = compile_s

    if cfg.select == "best-validation" and candidates:
        best = min(candidates, key=lambda c: (c[0], -c[1]))
        chosen_it, chosen_raw = best[1], jnp.asarray(best[2])
    else:
        chosen_it, chosen_raw = cfg.steps, raw
    tuned = {k: rounded(v) for k, v in values_of(chosen_raw).items()}
    start = {t.key: float(dict(cfg.start)[t.key]) for t in transforms}
    say(
        f"chosen iterate {chosen_it} ({cfg.select}): "
        + ", ".join(f"{k} = {v:g}" for k, v in tuned.items())
    )

    t0 = time.perf_counter()
    evaluation = evaluate(cfg, {"start": {}, "tuned": tuned}, dtype)
    timing["evaluation_s"] = time.perf_counter() - t0
    timing["total_s"] = time.perf_counter() - t_all
    result = TuneResult(cfg, log, start, tuned, chosen_it, evaluation, timing)
    write_outputs(result, out)
    say("")
    say(evaluation_table(result))
    say(
        f"\nparams.toml, log.csv, evaluation.md/.json written to {out}/ "
        f"({timing['total_s']:.0f} s)"
    )
    return result


_SHORT = {
    "weight_tracking": "w1",
    "weight_smoothness": "w2",
    "weight_speed": "w3",
    "release_threshold": "eta_rel",
    "horizon": "T_h",
    "release_rate": "Ldot_rel",
    "distance_gain": "k_d",
    "tracking_distance": "d_ref",
}


def _short(key: str) -> str:
    return _SHORT.get(key, key)


def _prepare_output(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise TuneError(str(out), "--out", "exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise TuneError(str(out), "--out", err.strerror or str(err)) from None
    if not os.access(out, os.W_OK):
        raise TuneError(str(out), "--out", "directory is not writable")


def _log_columns(cfg: TuneConfig) -> list[str]:
    return [
        "iteration",
        "batch",
        "objective",
        "validation",
        "grad_norm",
        "skipped",
        *soft.TERMS,
        "expected_emergency_steps",
        *cfg.tune,
        "wall_s",
    ]


def _write_log(path: Path, log: list[dict[str, Any]], cfg: TuneConfig) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    cols = _log_columns(cfg)
    writer.writerow(cols)
    for row in log:
        cells = []
        for c in cols:
            v = row.get(c)
            cells.append(
                "" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))
            )
        writer.writerow(cells)
    atomic_write(path, buf.getvalue().encode())


# --------------------------------------------------------------------------------------
# Hard-planner evaluation.


def evaluate(
    cfg: TuneConfig, points: Mapping[str, Mapping[str, float]], dtype: Any
) -> dict[str, Any]:
    """Hard planner (``rollout_batch``) on the test encounters, one run per point.

    Args:
        points: label → parameter values over the start point (``{}``: the start).

    Returns:
        JSON-able dict: per label the metric arrays' summaries and the per-run values.
    """
    scen, _ = encounter_batch(cfg, cfg.test_seed, cfg.test_scenarios, dtype)
    labels = list(points)
    plist = [Params.create(dtype, **{**dict(cfg.start), **points[k]}) for k in labels]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *plist)
    config = windowed(cfg.config, stacked)
    n = cfg.test_scenarios
    chunk = min(128, n * len(labels))
    fn = chunk_function(config, cfg.model, cfg.n_steps, chunk)
    point_idx = np.repeat(np.arange(len(labels)), n)
    scen_idx = np.tile(np.arange(n), len(labels))
    parts: list[dict[str, np.ndarray]] = []
    for s in range(0, len(point_idx), chunk):
        p, q = point_idx[s : s + chunk], scen_idx[s : s + chunk]
        real = len(p)
        p = np.concatenate([p, np.repeat(p[-1:], chunk - real)])
        q = np.concatenate([q, np.repeat(q[-1:], chunk - real)])
        metrics = jax.device_get(fn(_take(stacked, p), _take(scen, q)))
        parts.append({k: np.asarray(v)[:real] for k, v in metrics.items()})
    allm = {k: np.concatenate([m[k] for m in parts]) for k in parts[0]}
    result: dict[str, Any] = {
        "test_seed": cfg.test_seed,
        "test_scenarios": n,
        "n_steps": cfg.n_steps,
        "planner": cfg.planner,
        "model": cfg.model,
        "static": dict(cfg.static),
        "points": {},
    }
    for j, label in enumerate(labels):
        m = {k: v[point_idx == j] for k, v in allm.items()}
        safe = m["safe"].astype(bool)
        k = int(safe.sum())
        lo, hi = wilson_interval(k, n)
        result["points"][label] = {
            "params": {**{t: dict(cfg.start)[t] for t in cfg.tune}, **points[label]},
            "safe": k,
            "safe_rate": k / n,
            "safe_ci95": [lo, hi],
            "tracking_error_mean": float(np.mean(m["tracking_error_mean"])),
            "m_tet_min_mean": float(np.mean(m["m_tet_min"])),
            "m_tet_min_median": float(np.median(m["m_tet_min"])),
            "m_tet_min_min": float(np.min(m["m_tet_min"])),
            "d_bd_min_mean": float(np.mean(m["d_bd_min"])),
            "d_bd_min_median": float(np.median(m["d_bd_min"])),
            "d_bd_min_min": float(np.min(m["d_bd_min"])),
            "emergency_steps_mean": float(np.mean(m["emergency_steps"])),
            "window_overflow_steps": int(np.sum(m["window_overflow_steps"])),
            "per_run": {
                key: m[key].tolist()
                for key in (
                    "safe",
                    "d_bd_min",
                    "m_tet_min",
                    "tracking_error_mean",
                    "emergency_steps",
                )
            },
        }
    if len(labels) == 2:
        a = allm["safe"][point_idx == 0].astype(bool)
        b = allm["safe"][point_idx == 1].astype(bool)
        only_b, only_a = int((b & ~a).sum()), int((a & ~b).sum())
        result["paired"] = {
            "only_tuned_safe": only_b,
            "only_start_safe": only_a,
            "mcnemar_p": mcnemar_exact(only_b, only_a),
        }
    return result


def evaluation_table(result: TuneResult) -> str:
    """Markdown: start vs tuned on the test encounters (hard planner)."""
    ev = result.evaluation
    n = ev["test_scenarios"]
    lines = [
        f"Hard planner ({ev['planner']}, {ev['model']} USV), {n} held-out encounters "
        f"(test seed {ev['test_seed']}), {ev['n_steps']} steps each.",
        "",
        "| parameters | safe [%] (95 % Wilson CI) | tracking error mean d_xy [m] "
        "| m_tet,min mean / median / min [m] | d_bd,min mean / median / min [m] "
        "| emergency steps mean |",
        "|---|---|---|---|---|---|",
    ]
    for label, p in ev["points"].items():
        values = ", ".join(f"{_short(k)} {v:.4g}" for k, v in p["params"].items())
        lo, hi = p["safe_ci95"]
        lines.append(
            f"| {label}: {values} | {100 * p['safe_rate']:.1f} "
            f"({100 * lo:.1f}–{100 * hi:.1f}) | {p['tracking_error_mean']:.2f} "
            f"| {p['m_tet_min_mean']:.2f} / {p['m_tet_min_median']:.2f} / "
            f"{p['m_tet_min_min']:.2f} | {p['d_bd_min_mean']:.2f} / "
            f"{p['d_bd_min_median']:.2f} / {p['d_bd_min_min']:.2f} "
            f"| {p['emergency_steps_mean']:.1f} |"
        )
    if "paired" in ev:
        pr = ev["paired"]
        lines += [
            "",
            f"Paired on the same encounters: safe only with the tuned parameters "
            f"{pr['only_tuned_safe']}, only with the start {pr['only_start_safe']} "
            f"(exact McNemar p = {pr['mcnemar_p']:.3g}).",
        ]
    return "\n".join(lines)


def _toml_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    return json.dumps(str(value), ensure_ascii=False)


def params_toml(result: TuneResult) -> str:
    """``params.toml``: the tuned values over the run's own [params] table."""
    cfg = result.config
    params = {**dict(cfg.file_params), **result.tuned}
    params.pop("planner", None)
    lines = [
        f"# ttavo tune {cfg.name!r} ({cfg.source}): iterate {result.chosen_iteration} "
        f"of {cfg.steps} ({cfg.select}).",
        "# [params] is what `ttavo simulate --params` / `ttavo sweep --params` read;",
        "# [tune] is metadata (ignored by them).",
        "[params]",
    ]
    lines += [f"{k} = {_toml_scalar(v)}" for k, v in params.items()]
    lines += [
        "",
        "[tune]",
        f"name = {_toml_scalar(cfg.name)}",
        f"planner = {_toml_scalar(cfg.planner)}",
        f"model = {_toml_scalar(cfg.model)}",
        f"iteration = {result.chosen_iteration}",
        f"steps = {cfg.steps}",
    ]
    lines += [f"start_{k} = {_toml_scalar(float(v))}" for k, v in result.start.items()]
    return "\n".join(lines) + "\n"


def write_outputs(result: TuneResult, out: Path) -> None:
    cfg = result.config
    ev = dict(result.evaluation)
    ev["chosen_iteration"] = result.chosen_iteration
    ev["timing"] = {k: round(v, 2) for k, v in result.timing.items()}
    ev["device"] = str(jax.devices()[0])
    ev["cpu_count"] = os.cpu_count()
    md = (
        f"# ttavo tune {cfg.name!r}: held-out evaluation\n\n"
        + evaluation_table(result)
        + f"\n\nTuned: {', '.join(cfg.tune)} (iterate {result.chosen_iteration} of "
        f"{cfg.steps}, {cfg.select}); wall time {result.timing['total_s']:.0f} s on "
        f"{ev['device']} ({ev['cpu_count']} CPUs).\n"
    )
    for name, data in (
        ("params.toml", params_toml(result)),
        ("evaluation.md", md),
        ("evaluation.json", json.dumps(ev, indent=1) + "\n"),
        ("tune.toml", cfg.text or DEFAULT_TUNE_TOML),
    ):
        atomic_write(out / name, data.encode())


# --------------------------------------------------------------------------------------
# Command line.


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ttavo tune",
        description="Tune planner parameters by gradient descent through the soft "
        "planner on randomised encounters; evaluate with the hard planner on held-out "
        "encounters. Without CONFIG.toml, runs the built-in default.",
    )
    p.add_argument("config", nargs="?", metavar="CONFIG.toml", help="tuning file")
    p.add_argument(
        "--out", metavar="DIR", help="output directory (default tune-<name>)"
    )
    p.add_argument("--quiet", action="store_true", help="no per-iteration lines")
    return p


def cli_main(argv: Sequence[str] | None = None) -> int:
    """``ttavo tune [CONFIG.toml] [--out DIR] [--quiet]``; exit code (2: bad input)."""
    parser = _parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        cfg = load_tune(args.config)
        out = Path(args.out) if args.out else Path(f"tune-{cfg.name}")
        run_tuning(cfg, out, verbose=not args.quiet)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK
