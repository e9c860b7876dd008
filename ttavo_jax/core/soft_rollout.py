"""The differentiable closed loop of a differentiable planner, and the tuning objective.

:func:`soft_rollout` runs a planner's ``init`` and ``step`` (any
:class:`~ttavo_jax.planners.api.Planner` with ``differentiable=True``: a plug-in, or
TTA-VO's soft relaxation ``planners/tta_vo/relaxation.py``) in the closed loop of
``loop.closed_loop_step`` (the one the hard engine ``sim.rollout`` uses) as a
``lax.scan`` over the steps, with ``jax.checkpoint`` on the step (reverse mode stores
O(K) carries, not O(K) candidate grids), the USV models of ``vehicles.usv_step``
(kinematic by default) and the objective of :class:`Objective`, accumulated in the scan
carry. :func:`batch_objective` vmaps it over a batch of encounters with one shared
parameter point (``studies.tune`` differentiates it).

The planner is a static argument: it is only called (core never imports planners).
Two diagnostics are read when the planner reports them (docs/planners.md):
``p_emergency`` (() the weight of an emergency command, summed as ``emergency``) and
``window_overflow`` (() bool).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.core.loop import LoopStep, closed_loop_step, initial_usv, observe
from ttavo_jax.core.types import Config, Params, Scenario
from ttavo_jax.core.vehicles import UsvState

INACTIVE_CLEARANCE = 1e3  # m, stands for the +inf of inactive slots in the penalties


@dataclasses.dataclass(frozen=True)
class Objective:
    """Weights and scales of the tuning objective (static, hashable).

    Per scenario, with time means ⟨·⟩ over the K steps and softplus penalties
    p_s(x) = s·softplus(−x/s) (≈ −x for x ≪ −s, ≈ 0 for x ≫ s):

        J = tracking·⟨(d_xy − tracking_target)²⟩           [m²]
          + tether·⟨p_s(m_tet)⟩                              [m]
          + domain·⟨Σ_i p_s(d_bd,i)⟩                         [m], active vessels
          + hull·⟨Σ_i p_s(hull_i)⟩                           [m], sd − r_hull
          + smoothness·⟨‖v_cmd,k − v_cmd,k−1‖²⟩/Δt²          [(m/s²)²]

    ``tracking_target`` is a fixed 1 m (the paper's d_ref), not the tuned
    ``tracking_distance``, so that tuning d_ref cannot move the target.

    Attributes:
        tracking, tether, domain, hull, smoothness: term weights (units above⁻¹).
        penalty_scale: m, s of the softplus penalties.
        tracking_target: m.
    """

    tracking: float = 0.02
    tether: float = 1.0
    domain: float = 1.0
    hull: float = 2.0
    smoothness: float = 0.1
    penalty_scale: float = 0.5
    tracking_target: float = 1.0

    def replace(self, **changes: Any) -> Objective:
        return dataclasses.replace(self, **changes)


TERMS = ("tracking", "tether", "domain", "hull", "smoothness")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SoftCarry:
    usv: UsvState
    tether_length: jax.Array  # () m, L_tet^{k−1}
    state: Any  # the planner's state
    v_prev: jax.Array  # (2,) m/s, last command
    sums: jax.Array  # (5,) running sums of the TERMS
    m_tet_min: jax.Array  # () m
    d_bd_min: jax.Array  # () m
    emergency: jax.Array  # () Σ p_emergency
    overflow: jax.Array  # () int32 steps with a too small heading window


def _penalty(x: jax.Array, scale: float) -> jax.Array:
    return scale * jax.nn.softplus(-x / scale)


def initial_soft_carry(planner: Any, params: Params, scenario: Scenario) -> SoftCarry:
    """The scan carry at k = 0, as the hard engine starts (``sim.rollout``): the USV of
    ``loop.initial_usv``, L = L0, ``planner.init`` on the first observation; empty
    sums and minima."""
    dtype = scenario.usv_position.dtype
    usv = initial_usv(scenario)
    length = jnp.asarray(params.tether_length_nominal, dtype)
    obs, _ = observe(scenario, usv, jnp.zeros_like(scenario.dt), jnp.int32(0), length)
    inf = jnp.asarray(jnp.inf, dtype)
    return SoftCarry(
        usv=usv,
        tether_length=length,
        state=planner.init(params, obs),
        v_prev=jnp.zeros(2, dtype),
        sums=jnp.zeros(len(TERMS), dtype),
        m_tet_min=inf,
        d_bd_min=inf,
        emergency=jnp.zeros((), dtype),
        overflow=jnp.zeros((), jnp.int32),
    )


def objective_terms(
    objective: Objective,
    step: LoopStep,
    v_prev: jax.Array,
    k: jax.Array,
    dt: jax.Array,
) -> jax.Array:
    """(5,) the TERMS of step k, unweighted (:class:`Objective`).

    Args:
        step: the closed-loop step k (its soft plan and true-state metrics).
        v_prev: (2,) m/s, the command of step k − 1.
        k: () int32; dt: () s.
    """
    s = objective.penalty_scale
    m = step.metrics
    act = step.true_obs.active
    # Inactive slots hold +inf; replace before the penalty (finite gradients).
    d_bd = jnp.where(act, m.d_bd, INACTIVE_CLEARANCE)
    hull = jnp.where(act, m.hull, INACTIVE_CLEARANCE)
    dv = step.velocity_cmd - v_prev
    return jnp.stack(
        [
            (m.d_xy - objective.tracking_target) ** 2,
            _penalty(m.m_tet, s),
            jnp.sum(jnp.where(act, _penalty(d_bd, s), 0.0)),
            jnp.sum(jnp.where(act, _penalty(hull, s), 0.0)),
            jnp.where(k > 0, jnp.sum(dv * dv), 0.0) / (dt * dt),
        ]
    )


def _diagnostics(step: LoopStep) -> dict[str, Any]:
    diag = step.command.diagnostics
    return diag if isinstance(diag, dict) else {}


def _record(step: LoopStep) -> dict[str, jax.Array]:
    """The per-step values that ``soft_rollout(record=True)`` returns: the state and
    metrics, and the planner's diagnostics (TTA-VO's relaxation: p_forbidden_nom,
    p_release, p_emergency)."""
    m = step.metrics
    diag = {k: v for k, v in _diagnostics(step).items() if k != "window_overflow"}
    return {
        **diag,
        "p_usv": step.obs.usv_position,
        "v_cmd": step.velocity_cmd,
        "L_tet": step.tether_length,
        "d_xy": m.d_xy,
        "m_tet": m.m_tet,
        "d_bd": m.d_bd,
    }


def _summary(
    objective: Objective, carry: SoftCarry, n_steps: int
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(J (), diagnostics) from the final carry (see :func:`soft_rollout`)."""
    weights = jnp.asarray(
        [
            objective.tracking,
            objective.tether,
            objective.domain,
            objective.hull,
            objective.smoothness,
        ],
        carry.sums.dtype,
    )
    weighted = weights * carry.sums / n_steps
    info = {name: weighted[i] for i, name in enumerate(TERMS)}
    info.update(
        m_tet_min=carry.m_tet_min,
        d_bd_min=carry.d_bd_min,
        emergency=carry.emergency,
        window_overflow_steps=carry.overflow,
    )
    return jnp.sum(weighted), info


def soft_rollout(
    planner: Any,
    config: Config,
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    objective: Objective = Objective(),
    record: bool = False,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Closed loop with a differentiable planner, one scenario; differentiable.

    The step is wrapped in ``jax.checkpoint``: reverse mode stores one carry per step
    and recomputes the planner's step (TTA-VO's relaxation: its candidate grid), so
    memory stays bounded over thousands of steps. Vmap over scenarios outside
    (:func:`batch_objective`).

    Args:
        planner: static :class:`~ttavo_jax.planners.api.Planner` (already configured,
            ``registry.for_config``); its ``init`` and ``step`` are used.
        config: static options of the metrics (and of a configured built-in: size
            ``window_headings`` with ``rollout.windowed``).
        params: traced; the planner's own parameters in ``params.planner``.
        scenario: one encounter (``encounters.generate`` or ``sim.build.build``).
        n_steps: static K.
        model: static USV model.
        objective: static weights.
        record: static; also return the per-step ``trajectory`` (a dict of (K, …)
            arrays: p_usv, v_cmd, L_tet, d_xy, m_tet, d_bd and the planner's
            diagnostics) in the diagnostics.

    Returns:
        (objective J (), diagnostics: the five weighted TERMS, m_tet_min, d_bd_min,
        emergency (expected emergency steps), window_overflow_steps).
    """
    dt = scenario.dt

    def plan(obs, state):
        return planner.step(params, obs, state, dt)

    @jax.checkpoint
    def step(carry: SoftCarry, k: jax.Array) -> tuple[SoftCarry, Any]:
        now = closed_loop_step(
            plan,
            config,
            params,
            scenario,
            carry.usv,
            carry.tether_length,
            carry.state,
            k,
            model,
        )
        terms = objective_terms(objective, now, carry.v_prev, k, dt)
        m = now.metrics
        diag = _diagnostics(now)
        zero = jnp.zeros((), m.m_tet.dtype)
        overflow = jnp.asarray(diag.get("window_overflow", False)).astype(jnp.int32)
        carry = SoftCarry(
            usv=now.usv,
            tether_length=now.tether_length,
            state=now.state,
            v_prev=now.velocity_cmd,
            sums=carry.sums + terms,
            m_tet_min=jnp.minimum(carry.m_tet_min, m.m_tet),
            d_bd_min=jnp.minimum(carry.d_bd_min, jnp.min(m.d_bd)),
            emergency=carry.emergency + diag.get("p_emergency", zero),
            overflow=carry.overflow + overflow,
        )
        return carry, (_record(now) if record else None)

    carry0 = initial_soft_carry(planner, params, scenario)
    carry, traj = jax.lax.scan(step, carry0, jnp.arange(n_steps))
    value, info = _summary(objective, carry, n_steps)
    if record:
        info["trajectory"] = traj
    return value, info


@functools.partial(
    jax.jit, static_argnames=("planner", "config", "n_steps", "model", "objective")
)
def batch_objective(
    planner: Any,
    config: Config,
    params: Params,
    scenarios: Scenario,
    n_steps: int,
    model: str = "kinematic",
    objective: Objective = Objective(),
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Mean soft objective over a batch of scenarios (one shared parameter point).

    Returns:
        (mean J (), per-scenario diagnostics with leading axis B).
    """
    run = functools.partial(
        soft_rollout, planner, config, n_steps=n_steps, model=model, objective=objective
    )
    values, info = jax.vmap(run, in_axes=(None, 0))(params, scenarios)
    return jnp.mean(values), info
