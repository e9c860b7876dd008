"""Data model: static configuration, traced parameters, traced state.

docs/method.md §3-§4.

Three kinds of input are kept apart (docs/design.md, "Data model"):

* :class:`Config` — static options that change array shapes or code paths (grid sizes,
  planner variant, extensions). Hashable; passed to ``jax.jit`` as a static argument.
* :class:`Params` — every numeric parameter of docs/method.md §4 as an array leaf, so a
  batch of parameter points can be vmapped over and gradients taken through them.
* :class:`Obstacles`, :class:`Observation`, :class:`PlannerMemory` — traced state.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.core.names import (  # noqa: F401  (re-exported)
    EMERGENCIES,
    ENVELOPE_MODES,
    HEADING_SIDES,
    MODELS,
    RISK_SCREENINGS,
    TETHER_CONSTRAINTS,
)

MODE_NOMINAL, MODE_EVASIVE, MODE_EMERGENCY = 0, 1, 2


def _static(**kw: Any) -> Any:
    return dataclasses.field(metadata=dict(static=True), **kw)


@dataclasses.dataclass(frozen=True)
class Config:
    """Static planner configuration: static keys and extensions (docs/method.md §3-4).

    Attributes:
        heading_samples: N_ψ, headings on the starboard fan.
        speed_samples: N_u, speeds in ``linspace(u_min, u_max, N_u)``.
        depth_layers: N_z ≥ 2 depth layers over each obstacle's draft.
        boundary_samples: N_θ boundary samples per cross-section.
        heading_side: ``"starboard"`` (paper) or ``"both"`` (symmetric fan, 2N_ψ−1).
        planner: the planner's reference: a built-in name (``"tta-vo"``,
            ``"planar-vo"``, ``"basic-vo"``, ``"rh-search"``), an entry point of the
            ``ttavo_jax.planners`` group, ``"package.module:object"`` or
            ``"path/to/file.py:object"`` (``planners.registry``, docs/planners.md).
        envelope_mode: ``"sampled"`` (paper: max over the N_θ samples) or ``"exact"``
            (true maximum over each boundary ellipse; never smaller).
        vo_newton_iterations, vo_bisections: steps of the point–ellipse distance at
            the horizon end-point of each VO segment (VO accuracy setting; error
            < 1e-3 m, see ``geometry.ellipse_foot``).
        vo_margin: m, candidates whose clearance is ≤ this are forbidden. Inside
            the tolerance band of docs/method.md §2 [−1e-4, 0.05] m; absorbs the
            end-point distance's round-off so that no decision outside the band is
            wrong.
        risk_screening, emergency, tether_constraint, recovery_guard: docs/method.md §3
            extensions; the defaults are the paper's method.
        window_headings: None evaluates the whole fan (``plan_step``'s full forbidden
            mask); an int evaluates only that many admissible headings (exact when it
            is ≥ ``planner.window_size(params)``; the simulator sets it).
    """

    heading_samples: int = 150
    speed_samples: int = 13
    depth_layers: int = 10
    boundary_samples: int = 360
    heading_side: str = "starboard"
    planner: str = "tta-vo"
    envelope_mode: str = "sampled"
    vo_newton_iterations: int = 3
    vo_bisections: int = 5
    vo_margin: float = 0.01
    risk_screening: str = "center"
    emergency: str = "stop"
    tether_constraint: str = "hard"
    recovery_guard: bool = False
    window_headings: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.planner, str) or not self.planner:
            raise ValueError(
                f"planner must be a non-empty string, got {self.planner!r}"
            )
        choices = {
            "heading_side": HEADING_SIDES,
            "envelope_mode": ENVELOPE_MODES,
            "risk_screening": RISK_SCREENINGS,
            "emergency": EMERGENCIES,
            "tether_constraint": TETHER_CONSTRAINTS,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"{name} must be one of {allowed}, got {getattr(self, name)!r}"
                )
        for name in ("heading_samples", "speed_samples", "boundary_samples"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be ≥ 1")
        if int(self.depth_layers) < 2:
            raise ValueError("depth_layers must be ≥ 2")
        if not isinstance(self.recovery_guard, bool):
            raise ValueError("recovery_guard must be a boolean")

    @property
    def n_headings(self) -> int:
        """Number of candidate headings in the fan."""
        n = int(self.heading_samples)
        return n if self.heading_side == "starboard" else 2 * n - 1

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)


# Keys of docs/method.md §4 that are static (they change shapes or code paths): they
# live in Config.
STATIC_KEYS = (
    "heading_samples",
    "speed_samples",
    "depth_layers",
    "boundary_samples",
    "heading_side",
    "risk_screening",
    "emergency",
    "tether_constraint",
    "recovery_guard",
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Traced parameters: names, defaults of docs/method.md §4 (SI; ``_deg``: degrees).

    Every field is an array leaf: vmap over a stacked ``Params`` for sweeps, take
    ``jax.grad`` with respect to it for tuning.
    """

    tether_length_nominal: jax.Array = 22.5  # L0, m
    tether_length_max: jax.Array = 100.0  # L_max, m
    release_threshold: jax.Array = 0.9  # η_rel, –
    release_rate: jax.Array = 0.35  # L̇_rel, m/s
    recovery_rate: jax.Array = 0.2  # L̇_rec, m/s
    horizon: jax.Array = 8.5  # T_h, s
    risk_distance: jax.Array = 30.0  # d_risk, m
    speed_min: jax.Array = 0.1  # u_min, m/s
    speed_max: jax.Array = 1.3  # u_max, m/s
    heading_resolution_deg: jax.Array = 0.5  # Δψ_res, deg
    sampling_margin: jax.Array = 1.0  # δ_samp, m
    usv_safety_radius: jax.Array = 5.0  # r_safe, m
    fixed_domain_radius: jax.Array = 4.0  # r_fixed, m (basic-vo)
    cruise_speed: jax.Array = 1.2  # u0, m/s
    distance_gain: jax.Array = 0.25  # k_d, 1/s
    tracking_distance: jax.Array = 1.0  # d_ref, m
    weight_tracking: jax.Array = 0.8  # w1
    weight_smoothness: jax.Array = 0.4  # w2
    heading_step_max: jax.Array = 0.1  # Δψ_max, rad
    hull_radius: jax.Array = 1.5  # r_hull, m (metrics only)
    weight_speed: jax.Array = 0.0  # w3 (extension; paper: 0)
    # rh-search only (planners/rh_search, docs/rh_search.md); unused by the VO planners.
    replan_period: jax.Array = 1.0  # s, time between maneuver searches
    rh_horizon: jax.Array = 90.0  # s, prediction horizon (60 coarse steps)
    rh_margin_cap: jax.Array = 5.0  # m, predicted margins above this tie
    rh_tracking_gain: jax.Array = 0.5  # 1/s, target-tracking gain
    rh_switch_cost: jax.Array = 1.0  # m, cost of leaving the current maneuver
    # A plug-in planner's own parameters, by name (docs/planners.md); {} for the
    # built-ins, whose parameters are the fields above.
    planner: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def create(
        cls, dtype: Any = None, planner: dict | None = None, **values: Any
    ) -> Params:
        """Paper defaults (docs/method.md §4) overridden by ``values``, of ``dtype``.

        ``planner``: a plug-in planner's own parameter values, by name.
        """
        unknown = set(values) - set(PARAM_KEYS)
        if unknown:
            raise KeyError(f"unknown parameter(s): {sorted(unknown)}")
        dtype = dtype or jnp.result_type(float)
        merged = {k: values.get(k, getattr(cls, k)) for k in PARAM_KEYS}
        own = {k: jnp.asarray(v, dtype) for k, v in (planner or {}).items()}
        return cls(**{k: jnp.asarray(v, dtype) for k, v in merged.items()}, planner=own)

    def to_dict(self) -> dict[str, float]:
        """Scalar parameters as Python floats, keyed as in docs/method.md §4."""
        return {k: float(getattr(self, k)) for k in PARAM_KEYS}

    def replace(self, **changes: Any) -> Params:
        return dataclasses.replace(self, **changes)


PARAM_KEYS = tuple(f.name for f in dataclasses.fields(Params) if f.name != "planner")
# The rh-search planner's own parameters (the VO planners never read them).
RH_PARAM_KEYS = (
    "replan_period",
    "rh_horizon",
    "rh_margin_cap",
    "rh_tracking_gain",
    "rh_switch_cost",
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Obstacles:
    """Obstacle vessels in N fixed slots (docs/method.md §5; padding is inactive).

    Attributes:
        position: (N, 3) m, waterline reference point.
        velocity: (N, 2) m/s, horizontal.
        heading: (N,) rad, from +x counter-clockwise.
        length, beam, draft: (N,) m, cuboid dimensions L, B, D.
        active: (N,) bool, slot in use.
    """

    position: jax.Array
    velocity: jax.Array
    heading: jax.Array
    length: jax.Array
    beam: jax.Array
    draft: jax.Array
    active: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Observation:
    """What the planner sees at step t (Algorithm 1 inputs).

    Attributes:
        usv_position: (3,) m.
        usv_velocity: (2,) m/s, horizontal velocity v_USV,xy.
        hrov_position: (3,) m.
        hrov_velocity: (2,) m/s, horizontal velocity v_HROV,xy.
        route_direction: (2,) unit vector of the HROV's current route segment (LOS
            heading when d_xy = 0).
        obstacles: the obstacle slots.
        tether_length: () m, the winch's tether length L_tet^{t−Δt} (the simulator
            fills it; ``None`` where a test builds an observation by hand).
        route: (R, 2) m, the HROV's planned waypoints (the pair's mission plan),
            padded by repeating the last one.
        route_count: () int32, the number of real waypoints.
    """

    usv_position: jax.Array
    usv_velocity: jax.Array
    hrov_position: jax.Array
    hrov_velocity: jax.Array
    route_direction: jax.Array
    obstacles: Obstacles
    tether_length: Any = None
    route: Any = None
    route_count: Any = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Command:
    """What a planner asks of the USV and the winch for one step (docs/planners.md).

    The simulator checks and enforces it (``core.loop.enforce``): speeds outside
    [0, u_max] and lengths outside the tether limits and rates are clipped and
    counted; a non-finite command stops the USV and marks the run invalid.

    Attributes:
        speed: () m/s, water-relative speed.
        heading: () rad, from +x counter-clockwise.
        tether_length: () m, L_tet^t.
        diagnostics: optional pytree (a dict of arrays) recorded in the trajectory
            file. Keys the simulator reads when present (docs/planners.md):
            ``mode`` (() int32: 0 nominal, 1 evasive, 2 emergency), ``release``
            (() bool), ``velocity_nom`` ((2,) m/s), ``in_risk`` ((N,) bool),
            ``r_disc`` ((N,) m), ``pre_empty`` (() bool), ``window_overflow``
            (() bool).
    """

    speed: jax.Array
    heading: jax.Array
    tether_length: jax.Array
    diagnostics: Any = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlannerMemory:
    """Planner state carried from step to step.

    Attributes:
        tether_length: () m, L_tet^{t−Δt}.
        heading_cmd: () rad, ψ_cmd^{t−Δt}.
        separation_dir: (2,) last valid e_UH (docs/method.md §3, step 5; initially
            −route direction).
    """

    tether_length: jax.Array
    heading_cmd: jax.Array
    separation_dir: jax.Array

    @classmethod
    def initial(cls, params: Params, route_direction: jax.Array) -> PlannerMemory:
        """docs/method.md §4: L = L0, ψ_cmd_prev = route dir, e_UH = −route dir."""
        route_direction = jnp.asarray(route_direction)
        return cls(
            tether_length=jnp.asarray(params.tether_length_nominal),
            heading_cmd=jnp.arctan2(route_direction[1], route_direction[0]),
            separation_dir=-route_direction,
        )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlanOutput:
    """Result of one planner step (``plan_step``).

    Attributes:
        velocity_cmd: (2,) m/s, v_safe (zero in an emergency stop).
        heading_cmd: () rad, ψ_cmd.
        speed_cmd: () m/s, u_cmd = ‖v_safe‖.
        tether_length: () m, L_tet^t after the update.
        mode: () int32, 0 nominal, 1 evasive, 2 emergency.
        release: () bool, the release rule R_rel fired.
        r_disc: (N,) m, the planner's domain radius per obstacle slot.
        forbidden: (n_headings, n_speeds) bool, candidates inside V_forb.
        velocity_nom: (2,) m/s, LOS nominal velocity.
        in_risk: (N,) bool, obstacles in the risk set.
        overstretched: () bool, L_prev ≤ d_UH (degenerate envelope).
        heading_index: (n_c,) int32, fan position of each row of ``forbidden``.
        window_overflow: () bool, ``Config.window_headings`` was too small.
    """

    velocity_cmd: jax.Array
    heading_cmd: jax.Array
    speed_cmd: jax.Array
    tether_length: jax.Array
    mode: jax.Array
    release: jax.Array
    r_disc: jax.Array
    forbidden: jax.Array
    velocity_nom: jax.Array
    in_risk: jax.Array
    overstretched: jax.Array
    heading_index: jax.Array
    window_overflow: jax.Array




@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scenario:
    """One encounter, all traced: initial state, route, obstacles.

    docs/method.md §5, docs/files.md.

    Attributes:
        dt: () s, planning and integration period Δt.
        usv_position: (3,) m, initial USV position (at rest).
        hrov_position: (3,) m, initial HROV position; its depth stays constant.
        route: (R, 2) m, HROV waypoints; padded by repeating the last one.
        route_count: () int32, number of real waypoints (≥ 1).
        hrov_speed: () m/s, along the route, then the HROV stops.
        obstacles: initial obstacle slots (constant velocity).
        current: (2,) m/s, constant current added to the USV's ground velocity.
        obstacle_noise: (2,) [m, m/s], std of the position / velocity noise on what the
            planner sees of the obstacles (metrics always use the true state).
        noise_key: (2,) uint32 raw PRNG key data for that noise.
        surge_time_constant: () s, first-order model T_u.
        heading_time_constant: () s, first-order model T_ψ.
        yaw_rate_max: () rad/s, first-order model yaw-rate limit.
    """

    dt: jax.Array
    usv_position: jax.Array
    hrov_position: jax.Array
    route: jax.Array
    route_count: jax.Array
    hrov_speed: jax.Array
    obstacles: Obstacles
    current: jax.Array
    obstacle_noise: jax.Array
    noise_key: jax.Array
    surge_time_constant: jax.Array
    heading_time_constant: jax.Array
    yaw_rate_max: jax.Array
