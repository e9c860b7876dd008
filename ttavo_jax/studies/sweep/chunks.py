"""A sweep's output folder: the chunk plan, chunk files, the manifest and resuming.

Layout of DIR (docs/files.md): ``sweep.json`` (the manifest: the resolved sweep, its
hash and the provenance of the session that started it), ``chunks/chunk-GG-CCCCC.npz``
(the per-run metrics of chunk C of static group G, with the point and scenario index
of each run), then the merged results the workflow writes at the end.

Every file is written atomically (:func:`ttavo_jax.io.atomic.atomic_write`), so a run
stopped at any moment (Ctrl-C, a kill) leaves whole chunks only, and ``--resume``
continues from them. A chunk file that exists but cannot be read, or whose runs are
not the ones the plan puts there, is reported with a warning naming the file and is
computed again (never silently taken as missing, never used).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.sweep import Sweep
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.io.results import CorruptFile, json_text, npz_bytes, read_npz
from ttavo_jax.sim import sharding

# One chunk: (group index, chunk index, point indices (n,), scenario indices (n,)).
Chunk = tuple[int, int, np.ndarray, np.ndarray]
INDEX_KEYS = ("point", "scenario")


def plan(sweep: Sweep) -> list[Chunk]:
    """Every chunk of the sweep, group by group; within a group, point-major runs
    cut into ``chunk_size`` pieces (the last one may be shorter)."""
    n_scen, batch = sweep.scenarios, sweep.chunk_size
    out = []
    for g, (_, members) in enumerate(sweep.groups()):
        point_idx = np.repeat(np.asarray(members, np.int32), n_scen)
        scen_idx = np.tile(np.arange(n_scen, dtype=np.int32), len(members))
        for c in range(math.ceil(len(point_idx) / batch)):
            sl = slice(c * batch, (c + 1) * batch)
            out.append((g, c, point_idx[sl], scen_idx[sl]))
    return out


def chunk_path(out: Path, group: int, chunk: int) -> Path:
    return out / "chunks" / f"chunk-{group:02d}-{chunk:05d}.npz"


def write_chunk(out: Path, chunk: Chunk, metrics: Mapping[str, Any]) -> dict:
    """Store a chunk's metrics (first ``len(points)`` rows of each, the padding
    dropped) with its run indices; returns what was stored."""
    g, c, p, s = chunk
    data = {k: np.asarray(v)[: len(p)] for k, v in metrics.items()}
    data["point"], data["scenario"] = p, s
    atomic_write(chunk_path(out, g, c), npz_bytes(data))
    return data


def read_chunk(out: Path, chunk: Chunk) -> dict | None:
    """A stored chunk's metrics, or None if there is no file.

    A file that is corrupt or holds other runs than the plan's is reported with a
    warning on stderr naming it, and None is returned: the chunk is computed again
    and its file replaced.
    """
    g, c, p, s = chunk
    path = chunk_path(out, g, c)
    try:
        data = read_npz(path)
    except FileNotFoundError:
        return None
    except CorruptFile as err:
        _warn(f"unreadable chunk file, computing it again ({err})")
        return None
    if not all(k in data for k in INDEX_KEYS) or not (
        np.array_equal(data["point"], p) and np.array_equal(data["scenario"], s)
    ):
        _warn(f"chunk file {path} holds other runs than planned; computing it again")
        return None
    return data


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr)


def assemble(
    sweep: Sweep, chunks: Sequence[Chunk], results: Mapping[tuple[int, int], dict]
) -> dict[str, np.ndarray]:
    """Per-run metrics as (P, S) arrays from every chunk's stored metrics."""
    n_p, n_s = len(sweep.points), sweep.scenarios
    out: dict[str, np.ndarray] = {}
    for g, c, p, s in chunks:
        for key, value in results[(g, c)].items():
            if key in INDEX_KEYS:
                continue
            if key not in out:
                fill = False if value.dtype == bool else 0
                out[key] = np.full((n_p, n_s), fill, value.dtype)
            out[key][p, s] = value
    return out


# --------------------------------------------------------------------------------------
# The manifest.


def manifest(sweep: Sweep, provenance: Mapping[str, Any]) -> dict[str, Any]:
    """``sweep.json``: the hash, the resolved sweep and who started it."""
    return {
        "config_hash": sweep.config_hash,
        "name": sweep.name,
        "source": sweep.source,
        "sweep": sweep.canonical(),
        "provenance": dict(provenance),
    }


def differences(stored: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """What differs between two canonical sweeps, one phrase per top-level key
    (``ttavo_jax 0.1.0 → 0.2.0``, ``seed 0 → 1``, ``points``), compared as JSON."""
    stored, current = (json.loads(json.dumps(x)) for x in (stored, current))
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key), current.get(key)
        if a == b:
            continue
        simple = all(isinstance(x, str | int | float | type(None)) for x in (a, b))
        out.append(f"{key} {a} → {b}" if simple else key)
    return out


def _check_stored(sweep: Sweep, out: Path, resume: bool) -> bool:
    """Check an existing manifest; True if DIR must be started afresh.

    A DIR whose sweep never finished a chunk (a start that failed or was stopped
    before its first chunk) is started afresh without ``--resume``.
    """
    path = out / "sweep.json"
    try:
        stored = json.loads(path.read_text())
        stored_hash = stored["config_hash"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ConfigError(str(path), "config_hash", "unreadable manifest") from None
    if not resume:
        if not any((out / "chunks").glob("chunk-*.npz")):
            return True
        raise ConfigError(
            str(out),
            "--out",
            "already holds a sweep (sweep.json); pass --resume to continue it or "
            "choose another --out",
        )
    if stored_hash != sweep.config_hash:
        what = differences(stored.get("sweep") or {}, sweep.canonical())
        raise ConfigError(
            str(path),
            "config_hash",
            f"the stored sweep has hash {stored_hash} but {sweep.source} resolves "
            f"to {sweep.config_hash} (differs in: {', '.join(what) or 'unknown'}): "
            "refusing to resume a different configuration (use another --out)",
        )
    return False


def prepare_output(
    sweep: Sweep, out: Path, resume: bool, provenance: Mapping[str, Any]
) -> None:
    """Create DIR and its manifest, or check the stored hash when resuming.

    Raises:
        ConfigError: DIR holds a different sweep (hash mismatch, naming what
            differs), or holds a started sweep and ``resume`` is False, or DIR cannot
            be created.
    """
    if (out / "sweep.json").exists() and not _check_stored(sweep, out, resume):
        return
    if out.exists() and not out.is_dir():
        raise ConfigError(str(out), "--out", "exists and is not a directory")
    try:
        (out / "chunks").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(str(out), "--out", err.strerror or str(err)) from None
    text = json.dumps(manifest(sweep, provenance), indent=1, sort_keys=True) + "\n"
    atomic_write(out / "sweep.json", text)


def prepare_processes(
    sweep: Sweep, out: Path, resume: bool, provenance: Mapping[str, Any]
) -> None:
    """:func:`prepare_output` on process 0; the others check they see its DIR.

    All processes agree before going on: a problem on any of them stops all of them
    (ConfigError here, :class:`sharding.DistributedError` on the others).
    """
    pid, n_proc = jax.process_index(), jax.process_count()
    token = ""
    if pid == 0:
        try:
            prepare_output(sweep, out, resume, provenance)
            token = f"{os.getpid()}-{time.time_ns()}"
            record = {"token": token, "num_processes": n_proc}
            atomic_write(out / "processes.json", json.dumps(record) + "\n")
        except BaseException as err:
            sharding.fail("prepare", str(err))
            raise
    token = sharding.barrier("prepare", token or "ok")[0]
    problem = _shared_problem(sweep, out, pid, token) if pid != 0 else None
    if problem is not None:
        sharding.fail("shared", str(problem))
        raise problem
    sharding.barrier("shared")


def _shared_problem(sweep: Sweep, out: Path, pid: int, token: str):
    try:
        stored = json.loads((out / "processes.json").read_text())["token"]
        stored_hash = json.loads((out / "sweep.json").read_text())["config_hash"]
    except (OSError, ValueError, KeyError, TypeError):
        stored = stored_hash = None
    if stored != token:
        return ConfigError(
            str(out),
            "--out",
            f"process {pid} does not see the directory process 0 prepared "
            "(processes.json missing or from another run): every process needs "
            "DIR on one shared filesystem",
        )
    if stored_hash != sweep.config_hash:
        return ConfigError(
            str(out / "sweep.json"),
            "config_hash",
            f"process 0 stored hash {stored_hash} but process {pid} resolves "
            f"{sweep.source} to {sweep.config_hash}: every process must run the "
            "same sweep file and --params",
        )
    return None


def write_process_timing(out: Path, timing: Mapping[str, Any]) -> None:
    """A non-zero process's session record, for process 0 to merge."""
    pid = timing["process_id"]
    atomic_write(out / "chunks" / f"timing-process-{pid}.json", json_text(timing))


def merge_processes(
    out: Path, chunks: Sequence[Chunk], results: dict, n_proc: int
) -> list[Any]:
    """Read the other processes' chunks into ``results``; return their timings.

    Raises:
        ConfigError: a chunk is still missing or unreadable after every process
            finished (DIR is not shared).
    """
    missing = []
    for chunk in chunks:
        g, c = chunk[:2]
        if (g, c) not in results:
            data = read_chunk(out, chunk)
            if data is None:
                missing.append(chunk_path(out, g, c).name)
            else:
                results[(g, c)] = data
    if missing:
        raise ConfigError(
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
