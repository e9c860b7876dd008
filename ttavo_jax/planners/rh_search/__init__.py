"""rh-search: the receding-horizon maneuver search as a planner (docs/rh_search.md).

Entry point: :data:`RH_SEARCH` (registered by name in ``planners.registry``). The
search is ``search.py``, the refinement of the best candidates ``refine.py``.
"""

from __future__ import annotations

import functools

from ttavo_jax.core.types import Command, Config, Observation, Params
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.rh_search.search import RhMemory, rh_batch_planner, rh_plan

DESCRIPTION = "receding-horizon maneuver search (reference planner, not TTA-VO)"
READS = (
    "speed_max",
    "tether_length_nominal",
    "tether_length_max",
    "release_rate",
    "recovery_rate",
    "usv_safety_radius",
    "sampling_margin",
    "cruise_speed",
    "distance_gain",
    "tracking_distance",
    "replan_period",
    "rh_horizon",
    "rh_margin_cap",
    "rh_tracking_gain",
    "rh_switch_cost",
)


def init(params: Params, obs: Observation) -> RhMemory:
    """L = L0, ψ_cmd = route direction, track the HROV, re-plan at step 0."""
    return RhMemory.initial(params, obs.route_direction)


def _command(plan) -> Command:
    diag = {
        "mode": plan.mode,
        "release": plan.release,
        "velocity_nom": plan.v_nom,
        "in_risk": plan.in_risk,
        "r_disc": plan.r_disc,
        "pre_empty": plan.pre_empty,
        "window_overflow": plan.window_overflow,
    }
    return Command(plan.speed_cmd, plan.heading_cmd, plan.tether_length, diag)


def _step(config: Config, params, obs, memory, dt):
    plan, nxt = rh_plan(config, params, obs, memory, dt)
    return _command(plan), nxt


def _batch_step(config: Config, params, obs, memory, dt, capacity: int):
    del capacity  # the search is skipped on steps where no scenario re-plans
    plan, nxt = rh_batch_planner(config, params, dt)(obs, memory)
    return _command(plan), nxt


@functools.lru_cache(maxsize=64)
def configured(config: Config) -> Planner:
    """The planner for one static Config (cached: equal configs, the same planner)."""
    return Planner(
        name="rh-search",
        init=init,
        step=functools.partial(_step, config),
        batch_step=functools.partial(_batch_step, config),
        description=DESCRIPTION,
        reads=READS,
    )


def _step_default(params, obs, state, dt):
    return configured(Config(planner="rh-search")).step(params, obs, state, dt)


RH_SEARCH = Planner(
    name="rh-search",
    init=init,
    step=_step_default,
    configure=lambda config: configured(config.replace(planner="rh-search")),
    description=DESCRIPTION,
    reads=READS,
)
