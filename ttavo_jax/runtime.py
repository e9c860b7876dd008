"""Process-level runtime choices: deterministic CPU code and provenance records.

Nothing here runs at import. The ``ttavo`` entry point calls :func:`deterministic_cpu`
before JAX starts; library users who want the same bit-for-bit behaviour call it
themselves, first thing, before any JAX computation::

    import ttavo_jax
    ttavo_jax.deterministic_cpu()

Every output file records :func:`provenance` (docs/files.md).

The ``ttavo`` command also turns on JAX's persistent compilation cache
(:func:`enable_compilation_cache`) in a folder keyed by everything that may make a
stored executable wrong for this process (:func:`compilation_cache_dir`).
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import subprocess
import sys
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

DETERMINISTIC_FLAG = "--xla_cpu_max_isa=AVX"
ALLOW_FMA_ENV = "TTAVO_ALLOW_FMA"
CACHE_DIR_ENV = "TTAVO_CACHE_DIR"  # the root of the command's compilation caches
NO_CACHE_ENV = "TTAVO_NO_CACHE"  # "1": no persistent compilation cache


def deterministic_cpu() -> None:
    """Make XLA's CPU code give the same float32 bits at any batch size.

    Adds ``--xla_cpu_max_isa=AVX`` to ``XLA_FLAGS`` unless ``XLA_FLAGS`` already names
    a max ISA or ``TTAVO_ALLOW_FMA=1``. Without FMA instructions the float32 results
    do not depend on the batch size, the chunk size or the number of devices, so a
    sweep's encounter rerun alone with ``ttavo simulate`` (a batch of one) reproduces
    its metrics exactly. The cost, measured at batch 4,096 float32: rollout 46k
    steps/s with AVX only vs 53k with the default ISA; the planner step is unchanged.

    It only takes effect if JAX's CPU backend has not started yet; if it has, the flag
    is still set (for subprocesses) and a ``RuntimeWarning`` says it came too late.
    """
    if os.environ.get(ALLOW_FMA_ENV) == "1":
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_max_isa" in flags:
        return
    os.environ["XLA_FLAGS"] = (flags + " " + DETERMINISTIC_FLAG).strip()
    if _backend_started():
        warnings.warn(
            "ttavo_jax.deterministic_cpu() called after JAX started its backend: "
            f"{DETERMINISTIC_FLAG} only applies to new processes",
            RuntimeWarning,
            stacklevel=2,
        )


def _backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - private module moved
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else False


def compilation_cache_dir(environ: Mapping[str, str] | None = None) -> Path | None:
    """The ``ttavo`` command's persistent compilation cache folder, or None if off.

    ``ROOT/jax-<ttavo_jax>-jax<jax>-jaxlib<jaxlib>-<x64|x32>-<digest>``: the package,
    jax and jaxlib versions and the default precision (``JAX_ENABLE_X64``) in the
    name, and a digest of ``XLA_FLAGS`` and of the CPU (model, instruction sets) so
    that a cache written under other flags, by another version or on another kind of
    machine sharing the home folder is never read. JAX's own key (the program, the
    compile options) then picks the entry inside. ROOT is ``TTAVO_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/ttavo_jax``, else ``~/.cache/ttavo_jax``. None with
    ``TTAVO_NO_CACHE=1``.

    Reads no module of JAX (the versions come from the installed metadata), so the
    command can call it before JAX is imported.
    """
    env = os.environ if environ is None else environ
    if env.get(NO_CACHE_ENV, "") not in ("", "0"):
        return None
    if env.get(CACHE_DIR_ENV):
        root = Path(env[CACHE_DIR_ENV])
    else:
        base = env.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = Path(base) / "ttavo_jax"
    x64 = env.get("JAX_ENABLE_X64", "").lower() in ("1", "true", "yes", "on")
    digest = hashlib.sha256(
        "\n".join([env.get("XLA_FLAGS", ""), _cpu_identity()]).encode()
    ).hexdigest()[:12]
    name = "-".join(
        [
            "jax",
            _distribution_version("ttavo_jax"),
            "jax" + _distribution_version("jax"),
            "jaxlib" + _distribution_version("jaxlib"),
            "x64" if x64 else "x32",
            digest,
        ]
    )
    return root / name


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in :func:`compilation_cache_dir`.

    For the ``ttavo`` command, before JAX is imported: sets the ``JAX_*`` environment
    variables JAX reads at import (every compiled program is stored, however small
    or quick to compile; the processes it starts inherit them). Does nothing and
    returns None with ``TTAVO_NO_CACHE=1`` or if ``JAX_COMPILATION_CACHE_DIR`` is
    already set (the user's own cache is kept). Returns the folder.
    """
    path = compilation_cache_dir()
    if path is None or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
    if "jax" in sys.modules:  # imported already: its config has read the variables
        import jax

        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path


def _distribution_version(name: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "none" if name != "ttavo_jax" else "0.1.0"


@functools.lru_cache(maxsize=1)
def _cpu_identity() -> str:
    """The CPU's architecture, model and instruction-set flags (Linux), else what
    :mod:`platform` knows."""
    parts = [platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "flags", "Features"):
                    parts.append(value.strip())
                if not line.strip() and len(parts) > 2:
                    break  # the first processor is enough
    except OSError:
        pass
    return "\n".join(parts)


def determinism() -> str:
    """The CPU ISA choice in effect: ``"avx"``, ``"fma-allowed"`` or the named flag."""
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in flags.split():
        if "xla_cpu_max_isa" in flag:
            return "avx" if flag == DETERMINISTIC_FLAG else flag.lstrip("-")
    return "fma-allowed"


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the source checkout the package runs from (``+dirty`` if the
    tracked files differ from it), or None outside a git checkout."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None


def provenance() -> dict[str, Any]:
    """Where a result came from, as a JSON-able dict.

    Keys: ``ttavo_jax`` (package version), ``git_commit`` (or None), ``python``,
    ``jax``, ``jaxlib``, ``numpy`` (versions), ``platform``, ``xla_flags``,
    ``determinism`` (see :func:`determinism`), ``device`` (``platform:kind``),
    ``device_count``. Starts JAX's backend if it has not started.
    """
    import jax
    import numpy as np

    from ttavo_jax._version import __version__

    try:
        import jaxlib

        jaxlib_version = getattr(jaxlib, "__version__", None)
    except ImportError:  # pragma: no cover
        jaxlib_version = None
    devices = jax.devices()
    return {
        "ttavo_jax": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib_version,
        "numpy": np.__version__,
        "platform": platform.platform(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "determinism": determinism(),
        "device": f"{devices[0].platform}:{devices[0].device_kind}",
        "device_count": len(devices),
    }
