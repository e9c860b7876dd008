"""Finding planners by reference, and checking them before anything runs.

A reference (``Config.planner``, ``planner = …`` in files, ``--planner``) is one of
(docs/planners.md, "Plugging a planner in"):

* a built-in name: ``tta-vo``, ``planar-vo``, ``basic-vo``, ``rh-search``,
  ``rh-robust``;
* the name of an entry point in the group ``ttavo_jax.planners`` (an installed
  package's ``[project.entry-points."ttavo_jax.planners"]``);
* ``package.module:object``, or ``path/to/file.py:object`` (relative to the current
  directory).

The built-ins are loaded by the same import path as a user's planner. Every failure is
a :class:`PlannerError`, one line ``REFERENCE: message``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import os
import sys
from typing import Any

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.core.types import Config
from ttavo_jax.planners.api import Planner

ENTRY_POINT_GROUP = "ttavo_jax.planners"
BUILTIN = {
    "tta-vo": "ttavo_jax.planners.tta_vo:TTA_VO",
    "planar-vo": "ttavo_jax.planners.tta_vo:PLANAR_VO",
    "basic-vo": "ttavo_jax.planners.tta_vo:BASIC_VO",
    "rh-search": "ttavo_jax.planners.rh_search:RH_SEARCH",
    "rh-robust": "ttavo_jax.planners.rh_robust:RH_ROBUST",
}
# The planners whose trajectories the paper's ablation compares (docs/method.md §3).
PAPER_VARIANTS = ("tta-vo", "planar-vo", "basic-vo")


class PlannerError(ConfigError):
    """A planner that cannot be loaded or breaks the interface; ``str`` is one line
    ``REFERENCE: message``."""

    def __init__(self, reference: str, message: str):
        super().__init__(reference, "", message)
        self.args = (f"{self.file}: {self.message}",)

    def __str__(self) -> str:
        return f"{self.file}: {self.message}"

    def __reduce__(self):
        return (type(self), (self.file, self.message))


def entry_points() -> dict[str, str]:
    """Installed planners: entry-point name → ``module:object``."""
    found = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    return {ep.name: ep.value for ep in found}


def _import_file(path: str) -> Any:
    """The module of a ``.py`` file (one module object per absolute path)."""
    full = os.path.abspath(path)
    if not os.path.isfile(full):
        raise FileNotFoundError(f"no such file {path!r}")
    name = "ttavo_plugin_" + hashlib.sha1(full.encode()).hexdigest()[:12]
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, full)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def _target(reference: str) -> str:
    if reference in BUILTIN:
        return BUILTIN[reference]
    installed = entry_points()
    if reference in installed:
        return installed[reference]
    if ":" in reference:
        return reference
    names = sorted(BUILTIN) + sorted(set(installed) - set(BUILTIN))
    raise PlannerError(
        reference,
        f"unknown planner; one of {', '.join(names)}, or "
        "'package.module:object' or 'path/to/file.py:object'",
    )


@functools.lru_cache(maxsize=128)
def load(reference: str) -> Planner:
    """The :class:`Planner` a reference names (module docstring); cached.

    Raises:
        PlannerError: unknown name, import failure, missing attribute, or an object
            that is not a Planner.
    """
    target = _target(reference)
    where, _, attr = target.rpartition(":")
    if not where or not attr:
        raise PlannerError(reference, "expected 'module:object' or 'file.py:object'")
    try:
        if where.endswith(".py"):
            module = _import_file(where)
        else:
            module = importlib.import_module(where)
    except Exception as err:  # any import-time failure of a plug-in: one line
        raise PlannerError(
            reference, f"cannot import {where!r}: {_line(err)}"
        ) from None
    obj = getattr(module, attr, None)
    if obj is None:
        raise PlannerError(reference, f"{where!r} has no attribute {attr!r}")
    if not isinstance(obj, Planner):
        raise PlannerError(
            reference,
            f"{attr!r} is a {type(obj).__name__}, not a ttavo_jax.Planner "
            "(see docs/planners.md)",
        )
    return obj


def for_config(config: Config) -> Planner:
    """The planner of ``config.planner``, configured with ``config`` if it asks."""
    planner = load(config.planner)
    if planner.configure is not None:
        try:
            planner = planner.configure(config)
        except Exception as err:
            raise PlannerError(config.planner, f"configure: {_line(err)}") from None
    return planner


def _line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return f"{type(err).__name__}: {text}" if str(err) else text


def source_digest(reference: str) -> str | None:
    """sha256 (16 hex digits) of a plug-in's source file; None for a built-in."""
    if reference in BUILTIN:
        return None
    where = _target(reference).rpartition(":")[0]
    if where.endswith(".py"):
        path = os.path.abspath(where)
    else:
        spec = importlib.util.find_spec(where)
        path = getattr(spec, "origin", None) if spec else None
    if not path or not os.path.isfile(path):
        return None
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()[:16]


def known() -> dict[str, str]:
    """Every planner that can be named without a path: name → target."""
    return {**BUILTIN, **entry_points()}
