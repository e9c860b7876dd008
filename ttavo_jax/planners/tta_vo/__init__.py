"""TTA-VO and its ablation variants as planners (docs/method.md §3, docs/planners.md).

Entry points: :data:`TTA_VO`, :data:`PLANAR_VO`, :data:`BASIC_VO` (registered by name
in ``planners.registry``). Algorithm 1 is ``planner.py``, the VO ``vo.py``, the
compacting batch engine ``batch.py``, the differentiable relaxation ``soft.py``
(as a planner for ``ttavo tune``: ``relaxation.py``).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from ttavo_jax.core.types import Command, Config, Observation, Params, PlannerMemory
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.tta_vo import batch, planner, relaxation

VARIANTS = {
    "tta-vo": "TTA-VO: tether-aware domain, finite-horizon VO, release/recovery",
    "planar-vo": "TTA-VO's ablation: tether-aware domain, no tether release/recovery",
    "basic-vo": "TTA-VO's ablation: fixed domain radius r_fixed, no release/recovery",
}
# The §4 parameters Algorithm 1 reads (listed by ``ttavo planners``).
READS = (
    "tether_length_nominal",
    "tether_length_max",
    "release_threshold",
    "release_rate",
    "recovery_rate",
    "horizon",
    "risk_distance",
    "speed_min",
    "speed_max",
    "heading_resolution_deg",
    "sampling_margin",
    "usv_safety_radius",
    "fixed_domain_radius",
    "cruise_speed",
    "distance_gain",
    "tracking_distance",
    "weight_tracking",
    "weight_smoothness",
    "heading_step_max",
    "weight_speed",
)


def init(params: Params, obs: Observation) -> PlannerMemory:
    """docs/method.md §4: L = L0, ψ_cmd_prev = route direction, e_UH = −route dir."""
    return PlannerMemory.initial(params, obs.route_direction)


def _diagnostics(pre: planner.Prelude, mode, pre_empty, overflow) -> dict:
    """The standard diagnostics of docs/planners.md from one step's decisions."""
    return {
        "mode": mode,
        "release": pre.release,
        "velocity_nom": pre.v_nom,
        "in_risk": pre.in_risk,
        "r_disc": pre.r_disc,
        "pre_empty": pre_empty,
        "window_overflow": overflow,
    }


def _step(config: Config, params, obs, memory, dt):
    """Algorithm 1 for one scenario (``prelude`` → ``evade`` → ``finish``)."""
    pre = planner.prelude(config, params, obs, memory, dt)
    ev = planner.evade(config, params, obs, memory, pre)
    _, heading, speed, mode, nxt = planner.finish(
        pre, ev.velocity, ev.has_choice, memory
    )
    # As the batch engine reports them: False where v_nom was safe (no grid).
    pre_empty = jnp.where(pre.nominal_safe, False, ev.pre_empty)
    overflow = jnp.where(pre.nominal_safe, False, ev.window_overflow)
    diag = _diagnostics(pre, mode, pre_empty, overflow)
    return Command(speed, heading, pre.tether_length, diag), nxt


def _batch_step(config: Config, params, obs, memory, dt, capacity: int):
    """The compacting engine over B scenarios (``batch.py``)."""
    out, nxt = batch.batch_planner(config, params, dt, capacity)(obs, memory)
    diag = _diagnostics(out.pre, out.mode, out.pre_empty, out.window_overflow)
    cmd = Command(out.speed_cmd, out.heading_cmd, out.pre.tether_length, diag)
    return cmd, nxt


@functools.lru_cache(maxsize=256)
def configured(config: Config) -> Planner:
    """The planner for one static Config (cached: equal configs, the same planner)."""
    name = config.planner
    return Planner(
        name=name,
        init=init,
        step=functools.partial(_step, config),
        batch_step=functools.partial(_batch_step, config),
        description=VARIANTS[name],
        reads=READS,
        relaxation=relaxation.configured(config),
    )


def _unconfigured(name: str) -> Planner:
    def configure(config: Config) -> Planner:
        return configured(config.replace(planner=name))

    def step(params, obs, state, dt):
        return configure(Config()).step(params, obs, state, dt)

    return Planner(
        name=name,
        init=init,
        step=step,
        configure=configure,
        description=VARIANTS[name],
        reads=READS,
        relaxation=relaxation.unconfigured(name),
    )


TTA_VO = _unconfigured("tta-vo")
PLANAR_VO = _unconfigured("planar-vo")
BASIC_VO = _unconfigured("basic-vo")
