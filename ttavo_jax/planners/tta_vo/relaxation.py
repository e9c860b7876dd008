"""TTA-VO's soft relaxation as a differentiable planner (``ttavo tune``).

The hard planner's command is piecewise constant in its parameters, so ``ttavo tune``
differentiates this stand-in instead (``Planner.relaxation`` of tta-vo, planar-vo and
basic-vo) and judges the result with the hard planner. Its step is
:func:`~ttavo_jax.planners.tta_vo.soft.soft_plan_step`; its own parameters are the
temperatures of :class:`~ttavo_jax.planners.tta_vo.soft.Temperatures`, read from
``params.planner`` by their field names (the ``[temperatures]`` table of a tuning
file).
"""

from __future__ import annotations

import dataclasses
import functools
import math

from ttavo_jax.core.types import Command, Config, Observation, Params, PlannerMemory
from ttavo_jax.planners.api import ParamSpec, Planner
from ttavo_jax.planners.tta_vo.soft import Temperatures, soft_plan_step

_DOCS = {
    "clearance": ("m", "temperature of the forbidden probability σ((m_VO − c)/τ)"),
    "cost": ("-", "temperature of the softmin over J/(w1 + w2 + w3)"),
    "risk": ("m", "temperature of the risk-set membership σ((d_risk − d)/τ)"),
    "release": ("m", "temperature of the release trigger σ((d_UH − η_rel·L)/τ)"),
    "tether": ("m/s", "temperature of V_tet membership σ(−excess/τ)"),
}
NAMES = tuple(f.name for f in dataclasses.fields(Temperatures))
PARAMS = tuple(
    ParamSpec(k, getattr(Temperatures, k), 1e-12, math.inf, *_DOCS[k]) for k in NAMES
)


def _init(params: Params, obs: Observation) -> PlannerMemory:
    return PlannerMemory.initial(params, obs.route_direction)


def _step(config: Config, params: Params, obs, memory, dt):
    """``soft_plan_step`` with the temperatures of ``params.planner``."""
    temps = Temperatures(**{k: params.planner[k] for k in NAMES})
    out, nxt = soft_plan_step(config, params, temps, obs, memory, dt)
    diag = {
        "p_forbidden_nom": out.p_forbidden_nom,
        "p_release": out.p_release,
        "p_emergency": out.p_emergency,
        "window_overflow": out.window_overflow,
    }
    return Command(out.speed_cmd, out.heading_cmd, out.tether_length, diag), nxt


@functools.lru_cache(maxsize=256)
def configured(config: Config) -> Planner:
    """The relaxation of ``config.planner``'s variant for one static Config (cached:
    equal configs, the same planner, one compilation)."""
    return Planner(
        name=f"{config.planner}-soft",
        init=_init,
        step=functools.partial(_step, config),
        params=PARAMS,
        differentiable=True,
        description=f"soft relaxation of {config.planner} (ttavo tune)",
    )


def unconfigured(name: str) -> Planner:
    """The relaxation of variant ``name``, configured by the tuner's Config."""

    def configure(config: Config) -> Planner:
        return configured(config.replace(planner=name))

    def step(params, obs, state, dt):
        return configure(Config()).step(params, obs, state, dt)

    return Planner(
        name=f"{name}-soft",
        init=_init,
        step=step,
        params=PARAMS,
        configure=configure,
        differentiable=True,
        description=f"soft relaxation of {name} (ttavo tune)",
    )
