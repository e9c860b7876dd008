"""rh-search: the receding-horizon maneuver search as a planner (docs/rh_search.md).

Entry point: :data:`RH_SEARCH` (registered by name in ``planners.registry``). The
search is ``search.py``, the refinement of the best candidates ``refine.py``, the
scoring of predicted paths ``score.py`` and its screened domain distances
``screen.py``.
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


def search_planner(name, init, plan, batch_planner, description, reads, params=()):
    """A receding-horizon search as a :class:`Planner` (rh-search, rh-robust).

    ``plan(config, params, obs, memory, dt) -> (RhPlan, memory)`` is one scenario's
    step and ``batch_planner(config, params, dt)`` its batched ``plan_fn`` (the
    candidate search skipped on steps where no scenario re-plans). The planner
    configures itself with the static :class:`Config` (cached per config).
    """

    def step(config, params_, obs, memory, dt):
        out, nxt = plan(config, params_, obs, memory, dt)
        return _command(out), nxt

    def batch_step(config, params_, obs, memory, dt, capacity: int):
        del capacity  # the search is skipped on steps where no scenario re-plans
        out, nxt = batch_planner(config, params_, dt)(obs, memory)
        return _command(out), nxt

    @functools.lru_cache(maxsize=64)
    def configured(config: Config) -> Planner:
        return Planner(
            name=name,
            init=init,
            step=functools.partial(step, config),
            batch_step=functools.partial(batch_step, config),
            params=params,
            description=description,
            reads=reads,
        )

    def step_default(params_, obs, state, dt):
        return configured(Config(planner=name)).step(params_, obs, state, dt)

    return Planner(
        name=name,
        init=init,
        step=step_default,
        params=params,
        configure=lambda config: configured(config.replace(planner=name)),
        description=description,
        reads=reads,
    )


RH_SEARCH = search_planner(
    "rh-search", init, rh_plan, rh_batch_planner, DESCRIPTION, READS
)
