"""Build the traced inputs of one encounter from its :class:`ScenarioSpec`.

:func:`build` pads the obstacles to N slots and the route to R waypoints and returns
the :class:`Simulation` (static Config, traced Params and Scenario, step count, model)
that :func:`ttavo_jax.sim.rollout.rollout` takes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import (
    PARAM_KEYS,
    STATIC_KEYS,
    Config,
    Obstacles,
    Params,
    Scenario,
)
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.sim.spec import DEFAULT_MAX_OBSTACLES, ScenarioSpec


@dataclasses.dataclass(frozen=True)
class Simulation:
    """Everything ``rollout`` needs for one scenario file.

    Attributes:
        config: static planner options.
        params: traced parameters.
        scenario: traced scenario (obstacles padded to the slot count).
        n_steps: static number of steps K.
        model: static USV model name.
        n_obstacles: real obstacle count (the first slots are the active ones).
    """

    config: Config
    params: Params
    scenario: Scenario
    n_steps: int
    model: str
    n_obstacles: int


def noise_key_data(seed: int | tuple[int, int]) -> np.ndarray:
    """(2,) uint32 raw key data: [seed >> 32, seed & 0xffffffff], or (hi, lo) as given.

    For seeds below 2³² this equals ``jax.random.key_data(jax.random.PRNGKey(seed))``
    (threefry).
    """
    if isinstance(seed, tuple):
        return np.asarray(seed, np.uint32)
    return np.asarray([(seed >> 32) & 0xFFFFFFFF, seed & 0xFFFFFFFF], np.uint32)


def build(
    spec: ScenarioSpec,
    max_obstacles: int = DEFAULT_MAX_OBSTACLES,
    max_waypoints: int | None = None,
    dtype: Any = None,
    base_config: Config | None = None,
) -> Simulation:
    """Build the traced Scenario, Params and the static Config of a ScenarioSpec.

    Args:
        spec: a validated scenario.
        max_obstacles: obstacle slot count N (inactive slots are padded copies with
            ``active = False``).
        max_waypoints: route slot count R (default: the route's length, at least 2);
            the route is padded by repeating its last waypoint.
        dtype: float dtype (default: JAX's default float, float64 under x64).
        base_config: Config whose non-§4 fields (envelope mode, VO settings) are
            kept; the planner and the static docs/method.md §4 keys come from ``spec``.

    Raises:
        ValueError: more obstacles or waypoints than slots (a validated file never
            has more obstacles than the slot limit it was read with).
    """
    dtype = dtype or jnp.result_type(float)
    n_obs = len(spec.obstacles)
    if n_obs > max_obstacles:
        raise ValueError(
            f"obstacle: {n_obs} obstacles exceed the slot limit of {max_obstacles}"
        )
    n_route = len(spec.route)
    slots = max(2, n_route) if max_waypoints is None else max_waypoints
    if n_route > slots:
        raise ValueError(f"hrov.route: {n_route} waypoints exceed the limit {slots}")
    resolved = spec.resolved_params()
    config = (base_config or Config()).replace(
        planner=spec.planner, **{k: resolved[k] for k in STATIC_KEYS}
    )
    own = {**load_planner(spec.planner).defaults(), **spec.planner_params}
    params = Params.create(dtype, own, **{k: resolved[k] for k in PARAM_KEYS})

    obstacles = padded_obstacles(spec, max_obstacles, dtype)
    route = _pad([list(w) for w in spec.route], slots, list(spec.route[-1]))
    scenario = Scenario(
        dt=jnp.asarray(spec.dt, dtype),
        usv_position=jnp.asarray(spec.usv_position, dtype),
        hrov_position=jnp.asarray(spec.hrov_position, dtype),
        route=jnp.asarray(route, dtype),
        route_count=jnp.asarray(n_route, jnp.int32),
        hrov_speed=jnp.asarray(spec.hrov_speed, dtype),
        obstacles=obstacles,
        current=jnp.asarray(spec.current, dtype),
        obstacle_noise=jnp.asarray(
            [spec.noise_position_std, spec.noise_velocity_std], dtype
        ),
        noise_key=jnp.asarray(noise_key_data(spec.noise_seed)),
        surge_time_constant=jnp.asarray(spec.surge_time_constant, dtype),
        heading_time_constant=jnp.asarray(spec.heading_time_constant, dtype),
        yaw_rate_max=jnp.asarray(spec.yaw_rate_max, dtype),
    )
    return Simulation(config, params, scenario, spec.n_steps, spec.model, n_obs)


def _pad(rows: list[list[float]], n: int, fill: list[float]) -> np.ndarray:
    """(n, len(fill)) float64: ``rows`` then copies of ``fill``."""
    return np.asarray(rows + [fill] * (n - len(rows)), np.float64)


def padded_obstacles(spec: ScenarioSpec, slots: int, dtype: Any) -> Obstacles:
    """The spec's obstacles in ``slots`` slots; the inactive ones are far away, still.

    Headings convert degrees → rad in ``dtype`` (as :mod:`ttavo_jax.sim.encounters`
    does, so an exported encounter rebuilds bit-identically).
    """
    obs = spec.obstacles
    dims = _pad([[o.length, o.beam, o.draft] for o in obs], slots, [1.0, 1.0, 1.0])
    position = _pad([list(o.position) for o in obs], slots, [1e6, 1e6, 0.0])
    speed = _pad([[o.speed] for o in obs], slots, [0.0])[:, 0]
    heading_deg = _pad([[o.heading_deg] for o in obs], slots, [0.0])[:, 0]
    heading = jnp.deg2rad(jnp.asarray(heading_deg, dtype))
    speed_j = jnp.asarray(speed, dtype)
    velocity = speed_j[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    return Obstacles(
        position=jnp.asarray(position, dtype),
        velocity=velocity,
        heading=heading,
        length=jnp.asarray(dims[:, 0], dtype),
        beam=jnp.asarray(dims[:, 1], dtype),
        draft=jnp.asarray(dims[:, 2], dtype),
        active=jnp.arange(slots) < len(obs),
    )
