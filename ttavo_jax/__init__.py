"""ttavo_jax: vectorized JAX evaluator of tether-aware collision avoidance (TTA-VO).

Importing the package sets ``--xla_cpu_max_isa=AVX`` in ``XLA_FLAGS`` (unless
``XLA_FLAGS`` already names a max ISA, or ``TTAVO_ALLOW_FMA=1``): without FMA
instructions XLA's CPU code gives the same float32 bits whatever the batch size, the
chunk size or the number of devices, so a sweep's scenario rerun with ``ttavo simulate``
(a batch of one) reproduces its metrics exactly (README, "Determinism"). It only takes
effect if JAX's CPU backend has not started yet.
"""

import os as _os

if _os.environ.get("TTAVO_ALLOW_FMA") != "1":
    _flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_max_isa" not in _flags:
        _os.environ["XLA_FLAGS"] = (_flags + " --xla_cpu_max_isa=AVX").strip()

from ttavo_jax.core.planner import plan_step  # noqa: E402
from ttavo_jax.sim.rollout import rollout, rollout_batch  # noqa: E402
from ttavo_jax.core.types import (  # noqa: E402
    Config,
    Observation,
    Obstacles,
    Params,
    PlannerMemory,
    PlanOutput,
    Scenario,
)

__version__ = "0.1.0"

__all__ = [
    "Config",
    "Observation",
    "Obstacles",
    "Params",
    "PlanOutput",
    "PlannerMemory",
    "Scenario",
    "__version__",
    "plan_step",
    "rollout",
    "rollout_batch",
]
