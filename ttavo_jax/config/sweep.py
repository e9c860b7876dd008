"""The sweep file schema: ``[sweep]``, ``[generator]``, ``[params]`` and ``[[grid]]``.

A sweep file (TOML; docs/files.md lists every key, ``sweeps/*.toml`` are examples)
names a scenario count, a seed, the run length, the encounter generator's settings
(:mod:`ttavo_jax.config.generator`) and a parameter grid: one or more ``[[grid]]``
tables, each a Cartesian product over docs/method.md §4 keys (traced or static),
``planner`` and ``model`` (:mod:`ttavo_jax.config.grid`). Without a file,
``ttavo sweep`` runs the built-in default (package data ``config/defaults/sweep.toml``,
also reachable as ``builtin:default``).

Everything here is pure Python: a malformed file raises
:class:`~ttavo_jax.config.kit.ConfigError` before JAX computes anything and before any
output folder exists. :func:`check_memory` is the machine-dependent size check the
sweep workflow runs just before it creates its folder.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from ttavo_jax.config import kit
from ttavo_jax.config.generator import parse_generator
from ttavo_jax.config.grid import SETTING_KEYS, Point, base_point, grid_points
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.situations import load_situations
from ttavo_jax.core.types import MODELS, PARAM_KEYS, Config
from ttavo_jax.planners.registry import source_digest
from ttavo_jax.sim.encounters import EncounterSpec
from ttavo_jax.sim.spec import ScenarioSpec

FORMAT_VERSION = 1
DTYPES = ("float32", "float64")
BUILTIN = "builtin:default"
DEFAULT_SOURCE = "<default sweep>"
# Counts index int32 arrays (point, scenario and chunk indices): bounded by int32.
MAX_COUNT = 2**31 - 1

TOP_KEYS = ("sweep", "generator", "params", "grid")
SWEEP_REQUIRED = ("duration", "dt")  # and scenarios, unless situations names them
SWEEP_OPTIONAL = (
    "scenarios",
    "name",
    "seed",
    "chunk_size",
    "capacity",
    "dtype",
    "model",
    "avoidability",
    "situations",
)


# --------------------------------------------------------------------------------------
# The resolved sweep.


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A validated sweep file.

    Attributes:
        name: sweep name (default output folder ``sweep_out/<name>``).
        source: the file it came from (for messages).
        scenarios: number of generated encounters S.
        seed: PRNG seed; scenario i uses ``fold_in(key(seed), i)``.
        duration, dt: s, run length and planning period.
        chunk_size: (scenario, point) runs per compiled batch.
        capacity: evasion slots per compaction round of ``rollout_batch`` (speed
            only; the results do not depend on it).
        dtype: ``"float32"`` | ``"float64"``.
        generator: encounter generator settings.
        points: the parameter points P, in grid order.
        swept: keys that take more than one value over the points.
        avoidability: classify every encounter (docs/avoidability.md, "In sweeps").
        exclude_unavoidable: ``[generator] exclude_unavoidable``: redraw the
            encounters proven unavoidable (deterministic per scenario key).
        situations: ``[sweep] situations``: ``(name, spec)`` of fixed encounters
            run instead of generated ones (:mod:`ttavo_jax.config.situations`).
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
    avoidability: bool = False
    exclude_unavoidable: bool = False
    situations: tuple[tuple[str, ScenarioSpec], ...] = dataclasses.field(
        default=(), hash=False
    )

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    def canonical(self) -> dict[str, Any]:
        """Everything that determines the results (the hash input), the package
        version included: a sweep is never resumed by another version."""
        from ttavo_jax._version import __version__

        return {
            "format": FORMAT_VERSION,
            "ttavo_jax": __version__,
            "scenarios": self.scenarios,
            "seed": self.seed,
            "duration": self.duration,
            "dt": self.dt,
            "n_steps": self.n_steps,
            "chunk_size": self.chunk_size,
            "capacity": self.capacity,
            "dtype": self.dtype,
            "generator": dataclasses.asdict(self.generator)
            | ({"exclude_unavoidable": True} if self.exclude_unavoidable else {}),
            "points": [_canonical_point(p) for p in self.points],
        } | (
            {"situations": [[n, dataclasses.asdict(s)] for n, s in self.situations]}
            if self.situations
            else {}
        )

    @property
    def config_hash(self) -> str:
        return canonical_hash(self.canonical())

    def groups(self) -> list[tuple[tuple[Config, str], list[int]]]:
        """Static combinations in order of first appearance, with their points."""
        out: dict[tuple[Config, str], list[int]] = {}
        for j, p in enumerate(self.points):
            out.setdefault(p.group, []).append(j)
        return list(out.items())

    def point_index(self, text: str) -> int:
        """A point by label or index (``--point``); ConfigError if there is none."""
        labels = [p.label for p in self.points]
        if text in labels:
            return labels.index(text)
        try:
            return int(text)
        except ValueError:
            raise ConfigError(
                "command line",
                "--point",
                f"no point labelled {text!r} (see sweep.json)",
            ) from None


def _canonical_point(p) -> dict[str, Any]:
    """A point's hash input; a plug-in planner adds its parameters and a digest of
    its source file, so that a resume never reuses chunks of other planner code."""
    out = {"label": p.label, "settings": p.setting, "traced": p.values}
    if p.planner_params:
        out["planner_params"] = dict(p.planner_params)
    digest = source_digest(p.setting["planner"])
    if digest is not None:
        out["planner_source"] = digest
    return out


def canonical_hash(canonical: Mapping[str, Any]) -> str:
    """16 hex digits of the SHA-256 of the canonical JSON (sorted keys)."""
    text = json.dumps(canonical, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------
# Parsing.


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
        ConfigError: on the first problem found (one line naming file and key):
            unknown or missing keys, values out of range, counts beyond
            :data:`MAX_COUNT`, a run longer than :data:`kit.MAX_STEPS` steps, an empty
            ``[[grid]]`` table, two points with one label.
    """
    ctx = str(file)
    kit.check_keys(ctx, "", data, ("sweep",), TOP_KEYS[1:])
    run = _parse_run(ctx, kit.table(ctx, "sweep", data["sweep"]))
    gen_table = dict(kit.table(ctx, "generator", data.get("generator", {})))
    exclude = kit.boolean(
        ctx,
        "generator.exclude_unavoidable",
        gen_table.pop("exclude_unavoidable", False),
    )
    generator = parse_generator(ctx, gen_table)
    situations = _situations(ctx, run, generator)
    base, sources = base_point(ctx, data, run.pop("model"), params_file)
    points = grid_points(ctx, data, base, sources, generator)
    _check_run_count(ctx, len(points), run["scenarios"])
    swept = tuple(
        k
        for k in SETTING_KEYS + PARAM_KEYS
        if len({(p.setting | p.values)[k] for p in points}) > 1
    )
    return Sweep(
        source=ctx,
        generator=generator,
        points=tuple(points),
        swept=swept,
        exclude_unavoidable=exclude,
        situations=situations,
        **run,
    )


def _situations(ctx: str, run: dict[str, Any], generator: EncounterSpec) -> tuple:
    """Load ``[sweep] situations`` (popped from ``run``) and set ``run["scenarios"]``
    to their count; ``scenarios`` is required without situations and must match
    their count with them."""
    pattern = run.pop("situations")
    if pattern is None:
        if run["scenarios"] is None:
            raise ConfigError(ctx, "sweep.scenarios", "missing required key")
        return ()
    situations = load_situations(ctx, pattern, generator.slots)
    if run["scenarios"] not in (None, len(situations)):
        raise ConfigError(
            ctx,
            "sweep.scenarios",
            f"{run['scenarios']} given, but sweep.situations has {len(situations)}",
        )
    run["scenarios"] = len(situations)
    return situations


def _parse_run(ctx: str, sw: Mapping[str, Any]) -> dict[str, Any]:
    """The ``[sweep]`` table: Sweep fields, plus ``model`` (the base point's)."""
    kit.check_keys(ctx, "sweep.", sw, SWEEP_REQUIRED, SWEEP_OPTIONAL)
    name = sw.get("name", Path(ctx).stem if not ctx.startswith("<") else "sweep")
    dt = kit.positive(ctx, "sweep.dt", sw["dt"])
    duration = kit.number(ctx, "sweep.duration", sw["duration"])
    if duration <= 0:
        raise ConfigError(
            ctx, "sweep.duration", f"must be ≥ dt ({dt:g} s), got {duration:g}"
        )
    kit.steps(
        ctx, "sweep.duration", duration, dt,
        too_short=f"must be ≥ dt ({dt:g} s), got {duration:g}",
    )  # fmt: skip
    chunk_size = kit.integer(
        ctx, "sweep.chunk_size", sw.get("chunk_size", 256), 1, MAX_COUNT
    )
    capacity = kit.integer(
        ctx, "sweep.capacity", sw.get("capacity", chunk_size), 1, MAX_COUNT
    )
    return {
        "name": kit.name(ctx, "sweep.name", name),
        "scenarios": (
            kit.integer(ctx, "sweep.scenarios", sw["scenarios"], 1, MAX_COUNT)
            if "scenarios" in sw
            else None
        ),
        "situations": (
            kit.string(ctx, "sweep.situations", sw["situations"])
            if "situations" in sw
            else None
        ),
        "seed": kit.uint32(ctx, "sweep.seed", sw.get("seed", 0)),
        "duration": duration,
        "dt": dt,
        "chunk_size": chunk_size,
        "capacity": min(capacity, chunk_size),
        "dtype": kit.choice(ctx, "sweep.dtype", sw.get("dtype", "float32"), DTYPES),
        "model": kit.choice(ctx, "sweep.model", sw.get("model", "kinematic"), MODELS),
        "avoidability": kit.boolean(
            ctx, "sweep.avoidability", sw.get("avoidability", False)
        ),
    }


def _check_run_count(ctx: str, n_points: int, n_scenarios: int) -> None:
    runs = n_points * n_scenarios
    if runs > MAX_COUNT:
        raise ConfigError(
            ctx,
            "sweep.scenarios",
            f"{n_points} point(s) × {n_scenarios:,} scenarios is {runs:,} runs, more "
            f"than the limit of {MAX_COUNT:,}",
        )


# --------------------------------------------------------------------------------------
# Files.


def default_text() -> str:
    """The built-in default sweep's TOML text (package data)."""
    return (resources.files("ttavo_jax.config") / "defaults" / "sweep.toml").read_text()


def load_sweep(
    path: str | os.PathLike | None, params_file: str | os.PathLike | None = None
) -> Sweep:
    """Read and validate a sweep file (``None`` or ``"builtin:default"``: the built-in
    default sweep, reported as ``<default sweep>``)."""
    if path is None or str(path) == BUILTIN:
        data = kit.loads_toml(default_text(), DEFAULT_SOURCE)
        return parse_sweep(data, DEFAULT_SOURCE, params_file)
    return parse_sweep(kit.read_toml(path), path, params_file)


# --------------------------------------------------------------------------------------
# Size check (machine-dependent: run just before the output folder is created).

# Calibrated with XLA's memory_analysis() of the chunk function on CPU (float32,
# smoke and default sweeps): about 100–200 words per run and 14–16 words per
# (heading, speed, vessel) candidate of one evasion slot, for the window the planner
# uses. The estimate below is an upper bound: it counts the whole heading fan.
_RUN_WORDS = (256, 64)  # per run: constant + per vessel slot
_CANDIDATE_WORDS = 16
# Host memory per run (metric arrays and the results table as Python text, ≈ 80 B per
# cell) and per scenario (generated arrays and their table).
_RUN_HOST_BYTES = (80 * 60 + 24 * 20, 80 * 12 + 24)  # constant, per vessel slot
_SCENARIO_HOST_BYTES = (60 * 12 + 8 * 16 + 4 * 64, 60 * 9 + 8 * 10 + 4 * 32)


def physical_memory() -> int | None:
    """Bytes of physical memory (``SC_PHYS_PAGES × SC_PAGE_SIZE``), None if unknown."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def memory_estimate(sweep: Sweep) -> dict[str, int]:
    """Estimated peak bytes of a sweep: ``chunk`` (one compiled chunk's inputs and
    working set) and ``host`` (every scenario and every run's results on the host).

    A sweep records no trajectory, so neither depends on the step count.
    """
    itemsize = 8 if sweep.dtype == "float64" else 4
    n = sweep.generator.slots
    fan = max(p.setting["heading_samples"] * p.setting["speed_samples"]
              for p in sweep.points)  # fmt: skip
    chunk = itemsize * (
        sweep.chunk_size * (_RUN_WORDS[0] + _RUN_WORDS[1] * n)
        + sweep.capacity * _CANDIDATE_WORDS * fan * n
    )
    runs = len(sweep.points) * sweep.scenarios
    host = runs * (_RUN_HOST_BYTES[0] + _RUN_HOST_BYTES[1] * n) + sweep.scenarios * (
        _SCENARIO_HOST_BYTES[0] + _SCENARIO_HOST_BYTES[1] * n
    )
    return {"chunk": chunk, "host": host}


def check_memory(sweep: Sweep, available: int | None = None) -> None:
    """Refuse a sweep whose estimated memory exceeds the machine's.

    Args:
        sweep: the validated sweep.
        available: bytes (default :func:`physical_memory`; None: no check).

    Raises:
        ConfigError: naming ``sweep.chunk_size`` when the chunk dominates the
            estimate, else ``sweep.scenarios``.
    """
    available = physical_memory() if available is None else available
    if available is None:
        return
    est = memory_estimate(sweep)
    if est["chunk"] + est["host"] <= available:
        return
    have = f"more than this machine's {_size(available)} of memory"
    if est["chunk"] > est["host"]:
        raise ConfigError(
            sweep.source,
            "sweep.chunk_size",
            f"one chunk of {sweep.chunk_size:,} runs (capacity {sweep.capacity:,}) "
            f"needs about {_size(est['chunk'])}, {have}",
        )
    raise ConfigError(
        sweep.source,
        "sweep.scenarios",
        f"{sweep.scenarios:,} scenarios × {len(sweep.points)} point(s) need about "
        f"{_size(est['host'] + est['chunk'])} for the encounters and their results, "
        f"{have}",
    )


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError  # pragma: no cover
