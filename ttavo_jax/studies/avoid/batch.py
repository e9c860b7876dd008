"""Avoidability of many encounters, for sweeps (docs/avoidability.md, "In sweeps").

The class of an encounter depends on the scenario and on the physical parameters only
(the vehicle and tether limits and the domain's construction), not on the planner's
rules or weights. A sweep therefore classifies each encounter once per distinct
physical setting (:func:`physical_key`), usually once per encounter. Results are kept
in a cache file (a sweep's ``DIR/avoidability_<g>.npz``), written after every block of
encounters, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import io
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ttavo_jax.avoid.classify import AVOIDABLE, UNAVOIDABLE, UNDECIDED
from ttavo_jax.avoid.many import classify_many
from ttavo_jax.io.atomic import atomic_write

PHYSICAL_PARAMS = (
    "tether_length_nominal",
    "tether_length_max",
    "release_rate",
    "recovery_rate",
    "speed_max",
    "usv_safety_radius",
    "sampling_margin",
)
PHYSICAL_STATIC = ("depth_layers", "boundary_samples", "envelope_mode")
BLOCK = 50  # encounters per batch of the classification, and between two saves
MAX_THREADS = 4  # blocks classified at once, at most (default_threads)


def physical_key(config: Any, params: Mapping[str, float], model: str) -> str:
    """JSON key of what the class depends on: physical parameters, statics, model."""
    record = {k: float(params[k]) for k in PHYSICAL_PARAMS}
    record.update({k: getattr(config, k) for k in PHYSICAL_STATIC})
    record["model"] = model
    return json.dumps(record, sort_keys=True)


def take(tree: Any, i: Any) -> Any:
    """Row ``i`` (or rows, an index array) of a batched pytree as host arrays."""
    return jax.tree.map(lambda x: np.asarray(x)[i], tree)


def _load_cache(path: Path, digest: str, n: int) -> dict[str, np.ndarray] | None:
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    if str(data.get("digest")) != digest or data["cls"].shape[0] != n:
        raise ValueError(
            f"{path}: avoidability cache is of another sweep or setting; remove it"
        )
    return data


def _save(path: Path, data: Mapping[str, np.ndarray]) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **data)
    atomic_write(path, buffer.getvalue())


def classify_batch(
    config: Any,
    params: Any,
    scenarios: Any,
    n_steps: int,
    model: str,
    cache: str | Path | None = None,
    digest: str = "",
    progress: Callable[[int], None] | None = None,
    threads: int | None = None,
) -> dict[str, np.ndarray]:
    """Classify B encounters, :data:`BLOCK` at a time (``avoid.many.classify_many``:
    the classes and margins of ``avoid.classify.classify`` per encounter).

    The blocks run on ``threads`` threads at once (docs/avoidability.md, "In
    sweeps"): the classification's kernels keep about one core busy each, so the
    machine's other cores would idle. The first block runs alone (its compilations),
    the others in any order; a block's results do not depend on the thread or the
    order, so they are the same bits as one block after the other.

    Args:
        config, params: the static config and ONE parameter point (no batch axis).
        scenarios: Scenario pytree with a leading axis B (host or device arrays).
        n_steps, model: run length and USV model.
        cache: optional ``.npz`` path holding finished encounters (resumed, and
            written after every finished block, atomically, by the calling thread).
        digest: identifies the sweep and setting in the cache.
        progress: called with the number of encounters finished.
        threads: blocks at once (default :func:`default_threads`).

    Returns:
        ``cls`` (B,) str, ``d_bd_min``, ``m_tet_min``, ``seconds`` (B,) float (s, the
        encounter's share of the wall time), ``argument`` (B,) str, ``done`` (B,) bool.
    """
    n = int(np.asarray(scenarios.dt).shape[0])
    path = Path(cache) if cache is not None else None
    data = _load_cache(path, digest, n) if path is not None else None
    if data is None:
        data = {
            "cls": np.full(n, "", "<U11"),
            "argument": np.full(n, "", "<U16"),
            "d_bd_min": np.full(n, np.nan),
            "m_tet_min": np.full(n, np.nan),
            "seconds": np.zeros(n),
            "done": np.zeros(n, bool),
            "digest": np.asarray(digest),
        }
    todo = [i for i in range(n) if not data["done"][i]]
    size = max(1, min(BLOCK, len(todo)))
    blocks = [todo[start : start + size] for start in range(0, len(todo), size)]

    def one_block(block: list[int]) -> list[Any]:  # any thread: no file, no state
        rows = block + [block[-1]] * (size - len(block))  # one shape: one compile
        keys = [jax.random.key(i) for i in rows]
        return classify_many(
            config, params, take(scenarios, np.asarray(rows)), n_steps, model, keys
        )

    def finished(block: list[int], outcomes: list[Any], at_once: int) -> None:
        share = outcomes[0].seconds * size / len(block) / at_once
        for i, r in zip(block, outcomes, strict=False):
            data["cls"][i], data["argument"][i] = r.cls, r.argument
            data["d_bd_min"][i], data["m_tet_min"][i] = r.d_bd_min, r.m_tet_min
            data["seconds"][i], data["done"][i] = share, True
        if path is not None:
            _save(path, data)
        if progress is not None:
            progress(len(block))

    in_threads(one_block, blocks, threads or default_threads(), finished)
    return data


def default_threads() -> int:
    """Blocks classified at once: one per CPU core, at most :data:`MAX_THREADS`."""
    return max(1, min(MAX_THREADS, os.cpu_count() or 1))


def in_threads(
    work: Callable[[Any], Any],
    items: list[Any],
    threads: int,
    finished: Callable[[Any, Any, int], None],
) -> None:
    """``work(item)`` for every item, the first alone and the rest on ``threads``
    threads; ``finished(item, result, at_once)`` in the calling thread as each ends.

    A Ctrl-C (or an error) drops the items not started and waits for those in
    progress (XLA cannot cancel a computation) before it is passed on, so no thread
    is left running; their results are still passed to ``finished``, so nothing
    computed is lost. Only the calling thread writes files.
    """
    if not items:
        return
    finished(items[0], work(items[0]), 1)
    rest, at_once = items[1:], max(1, min(threads, len(items) - 1))
    if at_once == 1:
        for item in rest:
            finished(item, work(item), 1)
        return
    pool = concurrent.futures.ThreadPoolExecutor(at_once, "ttavo-classify")
    futures: dict[Any, Any] = {}
    try:
        futures = {pool.submit(work, item): item for item in rest}
        for future in concurrent.futures.as_completed(futures):
            item = futures.pop(future)
            finished(item, future.result(), at_once)
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        for future, item in futures.items():  # ended while we waited: keep them
            if not future.cancelled() and future.exception() is None:
                finished(item, future.result(), at_once)
        raise
    pool.shutdown(wait=True)


def reconcile(cls: np.ndarray, planner_safe: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Any safe planner run is a certificate: (classes, n upgraded, n contradictions).

    Args:
        cls: (B,) classes of the encounters.
        planner_safe: (B,) bool, some point of the same physical setting ran safe.

    Returns:
        the classes with undecided → avoidable where a planner ran safe, how many were
        upgraded, and how many were classed unavoidable although a planner ran safe (a
        bug in the proof: they are reported and left as they are so it shows).
    """
    cls = np.asarray(cls).copy()
    safe = np.asarray(planner_safe, bool)
    upgrade = safe & (cls == UNDECIDED)
    contradictions = int(np.sum(safe & (cls == UNAVOIDABLE)))
    cls[upgrade] = AVOIDABLE
    return cls, int(upgrade.sum()), contradictions


def digest_of(*parts: Any) -> str:
    """Short hash of JSON-able parts (sweep hash, physical key)."""
    text = json.dumps([str(p) for p in parts])
    return hashlib.sha256(text.encode()).hexdigest()[:16]
