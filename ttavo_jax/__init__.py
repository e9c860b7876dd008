"""ttavo_jax: vectorized JAX evaluator of tether-aware collision avoidance (TTA-VO).

Importing the package changes no global state (no environment variable, no JAX
setting). For float32 results that do not depend on the batch size, call
:func:`deterministic_cpu` before the first JAX computation (the ``ttavo`` command does).

The public names are imported on first use (PEP 562), so that ``import ttavo_jax.cli``
does not import JAX: the ``ttavo`` command sets up its Ctrl-C handling first.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the eager imports, for type checkers and IDEs
    from ttavo_jax._version import __version__
    from ttavo_jax.core.types import (
        Command,
        Config,
        Observation,
        Obstacles,
        Params,
        PlannerMemory,
        PlanOutput,
        Scenario,
    )
    from ttavo_jax.library import load_scenario, simulate
    from ttavo_jax.planners.api import ParamSpec, Planner
    from ttavo_jax.planners.host import host_planner
    from ttavo_jax.planners.registry import PlannerError
    from ttavo_jax.planners.tta_vo.planner import plan_step
    from ttavo_jax.runtime import deterministic_cpu, provenance
    from ttavo_jax.sim.rollout import rollout, rollout_batch

# Public name → the module that defines it.
_EXPORTS = {
    "Command": "ttavo_jax.core.types",
    "Config": "ttavo_jax.core.types",
    "Observation": "ttavo_jax.core.types",
    "Obstacles": "ttavo_jax.core.types",
    "Params": "ttavo_jax.core.types",
    "PlanOutput": "ttavo_jax.core.types",
    "PlannerMemory": "ttavo_jax.core.types",
    "Scenario": "ttavo_jax.core.types",
    "ParamSpec": "ttavo_jax.planners.api",
    "Planner": "ttavo_jax.planners.api",
    "PlannerError": "ttavo_jax.planners.registry",
    "host_planner": "ttavo_jax.planners.host",
    "load_scenario": "ttavo_jax.library",
    "simulate": "ttavo_jax.library",
    "deterministic_cpu": "ttavo_jax.runtime",
    "plan_step": "ttavo_jax.planners.tta_vo.planner",
    "provenance": "ttavo_jax.runtime",
    "rollout": "ttavo_jax.sim.rollout",
    "rollout_batch": "ttavo_jax.sim.rollout",
}
# Sub-packages that ``import ttavo_jax`` used to load as a side effect.
_SUBPACKAGES = ("core", "runtime", "sim", "planners")

__all__ = [
    "Command",
    "Config",
    "ParamSpec",
    "Planner",
    "PlannerError",
    "Observation",
    "Obstacles",
    "Params",
    "PlanOutput",
    "PlannerMemory",
    "Scenario",
    "__version__",
    "deterministic_cpu",
    "host_planner",
    "load_scenario",
    "plan_step",
    "provenance",
    "rollout",
    "rollout_batch",
    "simulate",
]


def _read_version() -> str:
    from ttavo_jax._version import __version__  # imports importlib.metadata

    return __version__


def __getattr__(name: str):
    if name == "__version__":
        value = _read_version()
    elif name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif name in _SUBPACKAGES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_SUBPACKAGES})
