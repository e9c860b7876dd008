"""The files of a tuning run's output folder (docs/files.md).

* :func:`prepare_output`: the folder checks, before anything is computed (a non-empty
  folder needs ``overwrite`` or ``resume``; a resumed run must have the same
  configuration);
* :func:`save_progress`: after every iteration, ``tune.toml`` (once),
  ``checkpoint.npz`` and ``log.csv``;
* :func:`save_checkpoint` / :func:`load_checkpoint`: ``checkpoint.npz``, the exact
  optimisation state, so that a resumed run gives the results of an uninterrupted one;
* :func:`write_outputs`: ``params.toml``, ``evaluation.md``, ``evaluation.json``.

Every file is written with :func:`ttavo_jax.io.atomic.atomic_write` and records
:func:`ttavo_jax.runtime.provenance` (log.csv in its first, comment line).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.tune import TuneConfig, parse_tune, toml_value
from ttavo_jax.core import soft_rollout
from ttavo_jax.core.types import PARAM_KEYS, STATIC_KEYS
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.studies.tune.evaluate import evaluation_table
from ttavo_jax.studies.tune.result import TuneResult

OUTPUT_FILES = (
    "tune.toml",
    "log.csv",
    "checkpoint.npz",
    "params.toml",
    "evaluation.md",
    "evaluation.json",
)


def prepare_output(
    out: Path, cfg: TuneConfig, overwrite: bool = False, resume: bool = False
) -> bool:
    """Check and create DIR before anything is computed; True if resuming a run.

    Raises:
        ConfigError: DIR is a file, not writable, or not empty without ``overwrite``
            or ``resume``; or (``resume``) it holds no run or a different one.
    """
    if overwrite and resume:
        raise ConfigError("command line", "--resume", "cannot be used with --overwrite")
    if out.exists() and not out.is_dir():
        raise ConfigError(str(out), "--out", "exists and is not a directory")
    entries = list(out.iterdir()) if out.is_dir() else []
    if entries and not (overwrite or resume):
        raise ConfigError(
            str(out),
            "--out",
            f"is not empty ({len(entries)} entries); pass --resume to continue the "
            "tuning run in it or --overwrite to replace it",
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(str(out), "--out", err.strerror or str(err)) from None
    if not os.access(out, os.W_OK):
        raise ConfigError(str(out), "--out", "directory is not writable")
    if entries and resume:
        _check_resume(out, cfg)
        return True
    if overwrite:
        for name in OUTPUT_FILES:
            (out / name).unlink(missing_ok=True)
    return False


def _check_resume(out: Path, cfg: TuneConfig) -> None:
    """The run in ``out`` (its tune.toml) has the configuration ``cfg``."""
    path = out / "tune.toml"
    if not path.is_file():
        raise ConfigError(str(out), "--resume", "holds no tuning run (no tune.toml)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(str(path), "--resume", f"unreadable ({err})") from None
    stored = parse_tune(kit.loads_toml(text, str(path)), path, text)
    for field in dataclasses.fields(TuneConfig):
        if field.name in ("source", "text"):
            continue
        if getattr(stored, field.name) != getattr(cfg, field.name):
            raise ConfigError(
                str(path),
                "--resume",
                f"the stored run differs from {cfg.source} in {field.name!r}: "
                "refusing to resume a different configuration (use --overwrite or "
                "another --out)",
            )


def save_progress(
    out: Path, cfg: TuneConfig, state: TrainState, prov: dict[str, Any]
) -> None:
    """After each finished iteration: ``tune.toml`` (with the first; a run stopped
    before it leaves an empty folder, which blocks no rerun), ``checkpoint.npz``, then
    ``log.csv``."""
    if not (out / "tune.toml").exists():
        atomic_write(out / "tune.toml", cfg.text)
    save_checkpoint(out / "checkpoint.npz", state, prov["ttavo_jax"])
    write_log(out / "log.csv", state.log, cfg, prov)


def _log_columns(cfg: TuneConfig) -> list[str]:
    return [
        "iteration",
        "batch",
        "objective",
        "validation",
        "grad_norm",
        "skipped",
        *soft_rollout.TERMS,
        "expected_emergency_steps",
        *cfg.tune,
        "wall_s",
    ]


def write_log(
    path: Path, log: list[dict[str, Any]], cfg: TuneConfig, prov: dict[str, Any]
) -> None:
    """``log.csv``: a ``# provenance: {json}`` line, the header, one row per iteration
    (floats to 6 significant digits, empty cells for values not computed)."""
    buf = io.StringIO()
    buf.write(f"# provenance: {json.dumps(prov, sort_keys=True)}\n")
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
    atomic_write(path, buf.getvalue())


# --------------------------------------------------------------------------------------
# The optimisation state and its checkpoint.


@dataclasses.dataclass
class TrainState:
    """Where the optimisation stands before iteration ``iteration``."""

    iteration: int
    raw: jax.Array  # (T,) raw values θ
    opt_state: Any  # optax state
    log: list[dict[str, Any]]  # one row per finished iteration
    candidates: list[tuple[float, int, np.ndarray]]  # (validation, iteration, raw)


def save_checkpoint(path: Path, state: TrainState, version: str) -> None:
    """``checkpoint.npz``: every array of ``state`` exactly, the log as JSON."""
    arrays = {
        "version": np.asarray(version),
        "iteration": np.asarray(state.iteration),
        "raw": np.asarray(state.raw),
        "log": np.asarray(json.dumps(state.log)),
        "candidate_validation": np.asarray([c[0] for c in state.candidates], float),
        "candidate_iteration": np.asarray([c[1] for c in state.candidates], int),
        "candidate_raw": np.asarray(
            [c[2] for c in state.candidates], np.asarray(state.raw).dtype
        ).reshape(len(state.candidates), np.size(state.raw)),
    }
    for i, leaf in enumerate(jax.tree.leaves(state.opt_state)):
        arrays[f"opt_{i}"] = np.asarray(leaf)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write(path, buf.getvalue())


def load_checkpoint(path: Path, initial: TrainState, version: str) -> TrainState:
    """The state stored at ``path`` (``initial`` if there is none yet).

    Raises:
        ConfigError: unreadable, from another package version, or of other shapes.
    """
    if not path.exists():
        return initial
    template = jax.tree.leaves(initial.opt_state)
    try:
        with np.load(path) as z:
            stored_version = str(z["version"])
            opt = [np.asarray(z[f"opt_{i}"]) for i in range(len(template))]
            raw, it = np.asarray(z["raw"]), int(z["iteration"])
            log = json.loads(str(z["log"]))
            cands = zip(
                z["candidate_validation"].tolist(),
                z["candidate_iteration"].tolist(),
                list(z["candidate_raw"]),
                strict=True,
            )
            candidates = [(v, i, r) for v, i, r in cands]
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise ConfigError(str(path), "--resume", f"unreadable ({err})") from None
    if stored_version != version:
        raise ConfigError(
            str(path),
            "--resume",
            f"written by ttavo_jax {stored_version}, this is {version}",
        )
    like = [np.asarray(initial.raw), *map(np.asarray, template)]
    if any(
        a.shape != b.shape or a.dtype != b.dtype
        for a, b in zip([raw, *opt], like, strict=True)
    ):
        raise ConfigError(str(path), "--resume", "does not match the configuration")
    treedef = jax.tree.structure(initial.opt_state)
    opt_state = jax.tree.unflatten(treedef, [jnp.asarray(x) for x in opt])
    return TrainState(it, jnp.asarray(raw), opt_state, log, candidates)


# --------------------------------------------------------------------------------------
# The results.


def provenance_text(prov: Mapping[str, Any]) -> str:
    """One line naming the package, its commit and the runtime (a Markdown footer)."""
    commit = prov.get("git_commit") or "no git commit"
    return (
        f"ttavo_jax {prov.get('ttavo_jax')} ({commit}); Python {prov.get('python')}, "
        f"JAX {prov.get('jax')}, NumPy {prov.get('numpy')}; device "
        f"{prov.get('device')}; XLA_FLAGS {prov.get('xla_flags') or '(none)'!r}; "
        f"determinism {prov.get('determinism')}."
    )


def params_toml(result: TuneResult) -> str:
    """``params.toml``: the tuned values over the run's own [params] table.

    ``[params]`` is what ``ttavo simulate --params`` / ``ttavo sweep --params`` read;
    ``[tune]`` and ``[provenance]`` are metadata that they ignore.
    """
    cfg = result.config
    params = {**dict(cfg.file_params), **result.tuned}
    params.pop("planner", None)
    # A planner's own parameters (file or tuned) go in [planner_params].
    own = {k: params.pop(k) for k in list(params) if k not in PARAM_KEYS + STATIC_KEYS}
    lines = [
        f"# ttavo tune {cfg.name!r} ({cfg.source}): iterate {result.chosen_iteration} "
        f"of {cfg.steps} ({cfg.select}).",
        "# [params] is what `ttavo simulate --params` / `ttavo sweep --params` read;",
        "# [tune] and [provenance] are metadata (ignored by them).",
        "[params]",
    ]
    lines += [f"{k} = {toml_value(v)}" for k, v in params.items()]
    if own:
        lines += ["", "[planner_params]"]
        lines += [f"{k} = {toml_value(v)}" for k, v in own.items()]
    lines += [
        "",
        "[tune]",
        f"name = {toml_value(cfg.name)}",
        f"planner = {toml_value(cfg.planner)}",
        f"model = {toml_value(cfg.model)}",
        f"iteration = {result.chosen_iteration}",
        f"steps = {cfg.steps}",
    ]
    lines += [f"start_{k} = {toml_value(float(v))}" for k, v in result.start.items()]
    lines += ["", "[provenance]"]
    lines += [
        f"{k} = {toml_value(v)}" for k, v in result.provenance.items() if v is not None
    ]
    return "\n".join(lines) + "\n"


def write_outputs(result: TuneResult, out: Path) -> None:
    """``params.toml``, ``evaluation.md`` and ``evaluation.json`` in ``out``
    (atomically, each file whole or not at all)."""
    cfg = result.config
    ev = dict(result.evaluation)
    ev["chosen_iteration"] = result.chosen_iteration
    ev["timing"] = {k: round(v, 2) for k, v in result.timing.items()}
    ev["device"] = str(jax.devices()[0])
    ev["cpu_count"] = os.cpu_count()
    ev["provenance"] = result.provenance
    md = (
        f"# ttavo tune {cfg.name!r}: held-out evaluation\n\n"
        + evaluation_table(result)
        + f"\n\nTuned: {', '.join(cfg.tune)} (iterate {result.chosen_iteration} of "
        f"{cfg.steps}, {cfg.select}); wall time {result.timing['total_s']:.0f} s on "
        f"{ev['device']} ({ev['cpu_count']} CPUs).\n\n"
        + provenance_text(result.provenance)
        + "\n"
    )
    for name, data in (
        ("params.toml", params_toml(result)),
        ("evaluation.md", md),
        ("evaluation.json", json.dumps(ev, indent=1) + "\n"),
    ):
        atomic_write(out / name, data)
