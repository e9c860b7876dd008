"""Generated encounters as scenario files (host side, no batch axis).

:func:`scenario_spec` turns ONE encounter of
:func:`ttavo_jax.sim.encounters.generate_batch` into the
:class:`~ttavo_jax.sim.spec.ScenarioSpec` that ``ttavo sweep --export`` writes;
:func:`take` picks that encounter out of the batched host pytrees.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from ttavo_jax.core.types import Scenario
from ttavo_jax.sim.encounters import EncounterInfo
from ttavo_jax.sim.spec import ObstacleSpec, ScenarioSpec


def scenario_spec(
    scenario: Scenario,
    info: EncounterInfo,
    duration: float,
    planner: str = "tta-vo",
    model: str = "kinematic",
    params: dict[str, Any] | None = None,
    planner_params: dict[str, float] | None = None,
) -> ScenarioSpec:
    """The scenario file of ONE generated encounter (host arrays, no batch axis).

    Floats are written as the float64 value of each stored number, so
    :func:`ttavo_jax.sim.build.build` of the file reproduces the arrays exactly (in
    the same dtype); only the padding of unused obstacle and route slots may differ,
    and it does not change any result.
    """
    n = int(info.n_vessels)
    obs = scenario.obstacles
    obstacles = tuple(
        ObstacleSpec(
            length=float(obs.length[i]),
            beam=float(obs.beam[i]),
            draft=float(obs.draft[i]),
            speed=float(info.speed[i]),
            heading_deg=float(info.heading_deg[i]),
            position=tuple(float(x) for x in obs.position[i]),
        )
        for i in range(n)
    )
    route = np.asarray(scenario.route)[: int(scenario.route_count)]
    return ScenarioSpec(
        duration=float(duration),
        dt=float(scenario.dt),
        usv_position=tuple(float(x) for x in scenario.usv_position),
        hrov_position=tuple(float(x) for x in scenario.hrov_position),
        route=tuple((float(x), float(y)) for x, y in route),
        hrov_speed=float(scenario.hrov_speed),
        obstacles=obstacles,
        planner=planner,
        model=model,
        params=dict(params or {}),
        planner_params=dict(planner_params or {}),
        current=tuple(float(c) for c in scenario.current),
        surge_time_constant=float(scenario.surge_time_constant),
        heading_time_constant=float(scenario.heading_time_constant),
        yaw_rate_max=float(scenario.yaw_rate_max),
        noise_position_std=float(scenario.obstacle_noise[0]),
        noise_velocity_std=float(scenario.obstacle_noise[1]),
        noise_seed=int(info.noise_seed),
    )


def take(tree: Any, index: int) -> Any:
    """Element ``index`` of a batched host pytree."""
    return jax.tree.map(lambda x: x[index], tree)
