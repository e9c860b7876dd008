"""The library path without internals: load a scenario, run a planner on it.

>>> import ttavo_jax as tj
>>> sim = tj.load_scenario("builtin:paper", planner="examples/my_planner.py:PLANNER")
>>> traj, metrics = tj.simulate(sim)
>>> metrics["safe"], metrics["d_bd_min"]

Both go through the same validation as the ``ttavo`` command (one-line
``ConfigError``/``PlannerError`` messages) and the same simulator (docs/planners.md).
"""

from __future__ import annotations

import os
from typing import Any

from ttavo_jax.sim.build import Simulation


def load_scenario(
    source: str | os.PathLike,
    planner: str | None = None,
    model: str | None = None,
    **values: Any,
) -> Simulation:
    """A scenario ready to simulate: ``builtin:NAME``, a scenario ``.toml`` file or a
    maritime-schema ``.json``.

    Args:
        source: as ``ttavo simulate`` takes it.
        planner: a planner reference (``ttavo planners``; default: the file's).
        model: a USV model (default: the file's).
        **values: §4 parameters or the planner's own, as ``--set`` takes them.

    Returns:
        :class:`~ttavo_jax.sim.build.Simulation`: ``config``, ``params``,
        ``scenario``, ``n_steps``, ``model``, ``n_obstacles``.
    """
    from ttavo_jax.config.params import apply_overrides
    from ttavo_jax.config.scenario_arg import load_scenario_arg
    from ttavo_jax.sim.build import build

    spec = load_scenario_arg(source)
    spec = apply_overrides(
        spec, str(source), [("load_scenario", values)], planner, model
    )
    return build(spec)


def simulate(sim: Simulation, record: bool = True) -> tuple[Any, dict[str, Any]]:
    """Run ``sim``'s planner on it: (trajectory (host arrays) or None, metrics dict)."""
    import jax

    from ttavo_jax.sim.rollout import rollout
    from ttavo_jax.studies.run import metrics_summary

    traj, metrics = rollout(
        sim.config, sim.params, sim.scenario, sim.n_steps, sim.model, record
    )
    traj, metrics = jax.device_get((traj, metrics))
    return traj, metrics_summary(metrics, sim.n_obstacles)
