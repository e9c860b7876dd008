"""Plain, frozen descriptions of one encounter (what a scenario file holds).

A :class:`ScenarioSpec` holds plain Python values: :mod:`ttavo_jax.config.scenario`
validates a file into one, :mod:`ttavo_jax.sim.encounters` exports a generated
encounter as one, and :func:`ttavo_jax.sim.build.build` turns one into the traced
:class:`~ttavo_jax.core.types.Scenario`. The keys and checks are in docs/files.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from ttavo_jax.core.types import PARAM_KEYS, STATIC_KEYS, Config, Params

DEFAULT_MAX_OBSTACLES = 8
USV_MODEL_DEFAULTS = {
    "surge_time_constant": 2.0,  # s, T_u
    "heading_time_constant": 1.5,  # s, T_ψ
    "yaw_rate_max": 0.3,  # rad/s
}
NOISE_DEFAULTS = {"position_std": 0.0, "velocity_std": 0.0, "seed": 0}
STATIC_DEFAULTS = {k: getattr(Config(), k) for k in STATIC_KEYS}
PARAM_DEFAULTS = {k: float(getattr(Params, k)) for k in PARAM_KEYS}
ALL_PARAM_KEYS = PARAM_KEYS + STATIC_KEYS


@dataclasses.dataclass(frozen=True)
class ObstacleSpec:
    """One ``[[obstacle]]``: L, B, D (m), speed (m/s), heading (deg), position (m)."""

    length: float
    beam: float
    draft: float
    speed: float
    heading_deg: float
    position: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """One encounter: the scenario-file keys of docs/files.md as plain values.

    Attributes:
        duration: s, simulated time; ``n_steps = round(duration/dt)``.
        dt: s, planning and integration period.
        usv_position: m, initial USV position (at rest).
        hrov_position: m, initial HROV position (its depth stays constant).
        route: m, HROV waypoints [x, y]; the first is the start.
        hrov_speed: m/s, along the route, then the HROV stops.
        obstacles: the ``[[obstacle]]`` tables.
        planner: the planner's reference (``planners.registry``, docs/planners.md).
        model: USV model, ``kinematic`` | ``first-order``.
        params: the ``[params]`` overrides (docs/method.md §4 keys, static included).
        planner_params: the ``[planner_params]``: a plug-in planner's own parameters
            (validated against its declarations; defaults filled by ``sim.build``).
        current: m/s, constant current on the USV.
        surge_time_constant, heading_time_constant, yaw_rate_max: first-order model
            (s, s, rad/s).
        noise_position_std, noise_velocity_std: obstacle observation noise (m, m/s).
        noise_seed: int, or raw key data (hi, lo).
    """

    duration: float
    dt: float
    usv_position: tuple[float, float, float]
    hrov_position: tuple[float, float, float]
    route: tuple[tuple[float, float], ...]
    hrov_speed: float
    obstacles: tuple[ObstacleSpec, ...] = ()
    planner: str = "tta-vo"
    model: str = "kinematic"
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    planner_params: Mapping[str, float] = dataclasses.field(default_factory=dict)
    current: tuple[float, float] = (0.0, 0.0)
    surge_time_constant: float = USV_MODEL_DEFAULTS["surge_time_constant"]
    heading_time_constant: float = USV_MODEL_DEFAULTS["heading_time_constant"]
    yaw_rate_max: float = USV_MODEL_DEFAULTS["yaw_rate_max"]
    noise_position_std: float = 0.0
    noise_velocity_std: float = 0.0
    noise_seed: int | tuple[int, int] = 0

    @property
    def n_steps(self) -> int:
        """Number of planner steps K = round(duration/dt)."""
        return int(round(self.duration / self.dt))

    def resolved_params(self) -> dict[str, Any]:
        """Every docs/method.md §4 key (defaults overridden by ``params``)."""
        out: dict[str, Any] = {**PARAM_DEFAULTS, **STATIC_DEFAULTS}
        out.update(self.params)
        return out

    def replace(self, **changes: Any) -> ScenarioSpec:
        return dataclasses.replace(self, **changes)
