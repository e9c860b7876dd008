"""Process-level runtime choices: deterministic CPU code and provenance records.

Nothing here runs at import. The ``ttavo`` entry point calls :func:`deterministic_cpu`
before JAX starts; library users who want the same bit-for-bit behaviour call it
themselves, first thing, before any JAX computation::

    import ttavo_jax
    ttavo_jax.deterministic_cpu()

Every output file records :func:`provenance` (docs/files.md).
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

DETERMINISTIC_FLAG = "--xla_cpu_max_isa=AVX"
ALLOW_FMA_ENV = "TTAVO_ALLOW_FMA"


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
