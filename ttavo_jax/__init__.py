"""ttavo_jax: vectorized JAX evaluator of tether-aware collision avoidance (TTA-VO).

Importing the package changes no global state (no environment variable, no JAX
setting). For float32 results that do not depend on the batch size, call
:func:`deterministic_cpu` before the first JAX computation (the ``ttavo`` command does).
"""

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
