"""rh-robust: rh-search on estimated, route-aware predictions (docs/rh_search.md).

Entry point: :data:`RH_ROBUST` (registered by name in ``planners.registry``). The
estimators are ``estimate.py``, the predictions ``predict.py``, the search and the
step ``search.py`` (rh-search's candidates, refinement and selection).
"""

from __future__ import annotations

from ttavo_jax.core.types import Observation, Params
from ttavo_jax.planners.api import ParamSpec
from ttavo_jax.planners.rh_robust.search import (
    DEFAULTS,
    RobustMemory,
    robust_batch_planner,
    robust_plan,
)
from ttavo_jax.planners.rh_search import READS as RH_READS
from ttavo_jax.planners.rh_search import search_planner

DESCRIPTION = (
    "rh-search on filtered obstacles, the HROV's planned route and the USV's own "
    "first-order model (reference planner under lags, turns, current, noise)"
)
READS = RH_READS
PARAMS = (
    ParamSpec(
        "usv_surge_time_s",
        DEFAULTS["usv_surge_time_s"],
        0.0,
        60.0,
        "s",
        "USV surge time constant T_u of its own model (0: kinematic)",
    ),
    ParamSpec(
        "usv_heading_time_s",
        DEFAULTS["usv_heading_time_s"],
        0.0,
        60.0,
        "s",
        "USV heading time constant T_psi of its own model (0: kinematic)",
    ),
    ParamSpec(
        "usv_yaw_rate_max",
        DEFAULTS["usv_yaw_rate_max"],
        0.01,
        100.0,
        "rad/s",
        "USV yaw-rate limit of its own model",
    ),
    ParamSpec(
        "obstacle_position_std",
        DEFAULTS["obstacle_position_std"],
        0.0,
        100.0,
        "m",
        "obstacle sensor's position noise (Kalman filter R)",
    ),
    ParamSpec(
        "obstacle_velocity_std",
        DEFAULTS["obstacle_velocity_std"],
        0.0,
        10.0,
        "m/s",
        "obstacle sensor's velocity noise (Kalman filter R)",
    ),
    ParamSpec(
        "obstacle_accel_std",
        DEFAULTS["obstacle_accel_std"],
        0.0,
        10.0,
        "m/s^1.5",
        "obstacles' white-acceleration level (Kalman filter Q)",
    ),
    ParamSpec(
        "tether_slack",
        DEFAULTS["tether_slack"],
        0.0,
        10.0,
        "m",
        "tether kept beyond the predicted d_UH now",
    ),
    ParamSpec(
        "tether_slack_rate",
        DEFAULTS["tether_slack_rate"],
        0.0,
        1.0,
        "m/s",
        "added slack per second of prediction",
    ),
)


def init(params: Params, obs: Observation) -> RobustMemory:
    """L = L0, ψ_cmd = route direction, USV at rest, filter at the first observation."""
    return RobustMemory.initial(params, obs)


RH_ROBUST = search_planner(
    "rh-robust",
    init,
    robust_plan,
    robust_batch_planner,
    DESCRIPTION,
    READS,
    PARAMS,
)
