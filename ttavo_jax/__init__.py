"""ttavo_jax: vectorized JAX evaluator of tether-aware collision avoidance (TTA-VO).

Importing the package changes no global state (no environment variable, no JAX
setting). For float32 results that do not depend on the batch size, call
:func:`deterministic_cpu` before the first JAX computation (the ``ttavo`` command does).
"""

from ttavo_jax._version import __version__
from ttavo_jax.core.planner import plan_step
from ttavo_jax.core.types import (
    Config,
    Observation,
    Obstacles,
    Params,
    PlannerMemory,
    PlanOutput,
    Scenario,
)
from ttavo_jax.runtime import deterministic_cpu, provenance
from ttavo_jax.sim.rollout import rollout, rollout_batch

__all__ = [
    "Config",
    "Observation",
    "Obstacles",
    "Params",
    "PlanOutput",
    "PlannerMemory",
    "Scenario",
    "__version__",
    "deterministic_cpu",
    "plan_step",
    "provenance",
    "rollout",
    "rollout_batch",
]
