"""A differentiable relaxation of the TTA-VO planner step, and a differentiable rollout.

The hard planner (``planner.plan_step``) decides with boolean masks and an argmin over
the candidate grid: its command is piecewise constant in the parameters, so it has no
useful gradient. :func:`soft_plan_step` replaces every decision of Algorithm 1 by a
probability and every selection by a weighted mean; each temperature of
:class:`Temperatures` controls one relaxation, and as all of them go to 0 the soft step
converges to the hard one on states that are not borderline (tests/test_soft.py):

* risk set: ρ_i = σ((d_risk − d_i)/τ_risk) (``risk_screening = "domain"``: d_i is the
  domain clearance sd0 − r_disc), times the active flag;
* forbidden probability of a candidate v: P_forb(v) = 1 − Π_i (1 − ρ_i f_i(v)), with
  f_i = σ((m_VO − c_i(v))/τ_clear), c_i the signed VO clearance of
  ``vo.velocity_clearance`` (m_VO = ``Config.vo_margin``). Kept in log space:
  log(1 − ρσ(y)) = logaddexp(−softplus(z), −softplus(−z) − softplus(y)), ρ = σ(z);
* safe probability of an admissible candidate: s_pre = 1 − P_forb (V_pre), and after a
  release s_pt = s_pre·σ(−excess/τ_tether) (V_pre ∩ V_tet, ``tether.tether_excess``).
  The Δψ_max window (V_adm) stays a hard mask: it is not a tuned parameter;
* selection (eq. select): softmin over the admissible candidates of
  J(v)/(w1 + w2 + w3) + κ·(−log s(v)) at temperature τ_cost, J from
  ``planner.selection_cost``. The price κ = :data:`FEASIBILITY_PRICE` of the
  log-probability of being unsafe makes infeasibility outweigh any cost saving as the
  temperatures go to 0 together (with log-weights log s − J/τ alone, a forbidden
  candidate that saves cost would keep a fixed share whatever the common scale).
  Dividing J by the weight sum keeps the soft step invariant to a common scale of the
  weights, as the argmin is (otherwise the optimiser could "tune" the temperature
  through the scale);
* "nothing is safe": E = Π_v (1 − s(v)) over the admissible candidates, the weight of
  the emergency command (the hard rule: V_safe = ∅);
* release trigger: R = P_forb(v_nom)·σ((d_UH − η_rel·L_prev)/τ_release); the tether
  length is the R / (1 − P_forb(v_nom)) / rest mixture of the released, recovered and
  kept lengths of ``tether.update_length``'s branches;
* command: (1 − P_nom)·v_nom + P_nom·[branch mixture of the soft selections and the
  emergency command]; the heading command is that of v_cmd + P_stop·(cos, sin)(ψ_prev)
  (1 m/s), so a certain stop keeps ψ_cmd_prev as the hard planner does.

``tether_constraint = "soft"``: after a release, V_safe = ∅ but V_pre ≠ ∅ has weight
E_pt − E_pre (E_pt ≥ E_pre), and selects over V_pre with J + 1000·max(excess, 0).
``emergency = "max-clearance"``: softmax over the admissible candidates of
(w(v) − ε_J·J/(w1 + w2 + w3))/τ_clear, w(v) the soft minimum over the obstacles of
c_i(v) + 1000 m·(1 − ρ_i); ε_J = :data:`MAX_CLEARANCE_TIE_WEIGHT` (1e-3 m) stands for
the hard planner's "exact ties broken by J" (near-ties closer than ε_J·ΔJ are
borderline).

The rollout (:func:`soft_rollout`) is a ``lax.scan`` over the steps with
``jax.checkpoint`` on the step (memory O(K) carries, not O(K) grids), the USV models of
``vehicles.usv_step`` (kinematic by default) and the objective of :class:`Objective`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, unit, wrap
from ttavo_jax.core.guidance import los_nominal
from ttavo_jax.core.metrics import step_metrics
from ttavo_jax.core.planner import (
    SOFT_TETHER_WEIGHT,
    planner_radius,
    selection_cost,
    tether_radius,
)
from ttavo_jax.sim.rollout import observe
from ttavo_jax.core.tether import (
    recovered_length,
    released_length,
    separation,
    separation_rate_limit,
    tether_excess,
)
from ttavo_jax.core.types import Config, Observation, Params, PlannerMemory, Scenario
from ttavo_jax.core.vehicles import UsvState, first_route_direction, usv_step
from ttavo_jax.core.vo import (
    candidate_headings,
    candidate_speeds,
    candidate_velocities,
    obstacle_frames,
    velocity_clearance,
)

LN2 = math.log(2.0)
TINY = 1e-30
MAX_CLEARANCE_TIE_WEIGHT = 1e-3  # m per unit of normalised J (ε_J, module docstring)
NO_RISK_CLEARANCE = 1e3  # m, soft-min sentinel when no obstacle is in the risk set
FEASIBILITY_PRICE = 5.0  # (m/s)², κ: price of −log P(v safe) in units of J/(Σw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Temperatures:
    """Temperatures of the soft relaxation (traced, so they can be annealed).

    Attributes:
        clearance: m, of the forbidden probability σ((m_VO − c)/τ).
        cost: –, of the softmin over J/(w1 + w2 + w3) ((m/s)² per unit weight).
        risk: m, of the risk-set membership σ((d_risk − d)/τ).
        release: m, of the release trigger σ((d_UH − η_rel·L_prev)/τ).
        tether: m/s, of V_tet membership σ(−excess/τ).
    """

    clearance: jax.Array = 0.075
    cost: jax.Array = 0.006
    risk: jax.Array = 0.3
    release: jax.Array = 0.075
    tether: jax.Array = 0.015

    @classmethod
    def create(cls, dtype: Any = None, **values: Any) -> Temperatures:
        """Defaults overridden by ``values``, as arrays of ``dtype``."""
        dtype = dtype or jnp.result_type(float)
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = set(values) - set(names)
        if unknown:
            raise KeyError(f"unknown temperature(s): {sorted(unknown)}")
        return cls(
            **{k: jnp.asarray(values.get(k, getattr(cls, k)), dtype) for k in names}
        )

    def scaled(self, factor: ArrayLike) -> Temperatures:
        """Every temperature times ``factor`` (→ 0: the hard planner)."""
        return jax.tree.map(lambda t: t * factor, self)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SoftPlan:
    """Result of one soft planner step.

    Attributes:
        velocity_cmd: (2,) m/s, the blended command.
        heading_cmd: () rad.
        speed_cmd: () m/s, ‖v_cmd‖.
        tether_length: () m, the blended L_tet^t.
        velocity_nom: (2,) m/s, LOS nominal velocity.
        p_forbidden_nom: () probability that v_nom ∈ V_forb (1 − mode 0 weight).
        p_release: () probability of the release rule R_rel.
        p_emergency: () weight of the emergency command (mode 2).
        r_disc: (N,) m, the planner's radius.
        risk: (N,) soft risk-set membership.
        d_xy: () m, horizontal USV–HROV distance.
        distance_3d: () m, d_UH.
        window_overflow: () bool, ``Config.window_headings`` was too small.
    """

    velocity_cmd: jax.Array
    heading_cmd: jax.Array
    speed_cmd: jax.Array
    tether_length: jax.Array
    velocity_nom: jax.Array
    p_forbidden_nom: jax.Array
    p_release: jax.Array
    p_emergency: jax.Array
    r_disc: jax.Array
    risk: jax.Array
    d_xy: jax.Array
    distance_3d: jax.Array
    window_overflow: jax.Array


# --------------------------------------------------------------------------------------
# Numerically safe building blocks (finite values and gradients everywhere).


def log1mexp(x: ArrayLike) -> jax.Array:
    """log(1 − eˣ) for x ≤ 0, stable, finite gradient (−inf → 0; 0 → log TINY)."""
    x = jnp.minimum(jnp.asarray(x), -TINY)
    near = x > -LN2
    a = jnp.log(-jnp.expm1(jnp.where(near, x, -1.0)))
    b = jnp.log1p(-jnp.exp(jnp.where(near, -1.0, x)))
    return jnp.where(near, a, b)


def soft_risk(
    config: Config,
    params: Params,
    temps: Temperatures,
    obstacles: Any,
    usv_xy: ArrayLike,
    sd0: ArrayLike,
    r_disc: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """Logit z_i (N,) of the risk-set membership ρ_i = σ(z_i), and ``active`` (N,).

    Soft ``vo.risk_set``: z = (d_risk − d)/τ_risk with d the centre distance
    (``"center"``) or the domain clearance sd0 − r_disc (``"domain"``).
    """
    if config.risk_screening == "center":
        dist = safe_norm(obstacles.position[:, :2] - jnp.asarray(usv_xy))
    else:
        dist = jnp.asarray(sd0) - r_disc
    return (params.risk_distance - dist) / temps.risk, obstacles.active


def log_not_forbidden(
    config: Config,
    temps: Temperatures,
    clearance: ArrayLike,
    risk_logit: ArrayLike,
    active: ArrayLike,
) -> jax.Array:
    """(…) log(1 − P_forb) from clearances (…, N) m (soft ``vo.forbidden``).

    Σ_i log(1 − ρ_i σ(y_i)), y = (m_VO − c)/τ_clear, ρ = σ(z), inactive slots add 0.
    """
    y = (config.vo_margin - jnp.asarray(clearance)) / temps.clearance
    z = jnp.asarray(risk_logit)
    term = jnp.logaddexp(-jax.nn.softplus(z), -jax.nn.softplus(-z) - jax.nn.softplus(y))
    return jnp.sum(jnp.where(active, term, 0.0), axis=-1)


def soft_select(
    logits: jax.Array, velocities: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Softmax-weighted mean velocity (2,) of (…) logits over (…, 2) candidates.

    Returns (velocity, any finite logit). With no finite logit the velocity is 0.
    """
    flat = logits.reshape(-1)
    ok = jnp.isfinite(flat)
    any_ok = jnp.any(ok)
    safe_logits = jnp.where(ok, flat, -jnp.inf)
    safe_logits = jnp.where(any_ok, safe_logits, 0.0)
    weights = jax.nn.softmax(safe_logits)
    v = weights @ velocities.reshape(-1, 2)
    return jnp.where(any_ok, v, 0.0), any_ok


def log_none(log_weights: jax.Array) -> jax.Array:
    """log Π_v (1 − s_v) from log s_v (…): the log probability that none holds."""
    return jnp.sum(log1mexp(log_weights))


def safe_heading(vec: jax.Array, fallback: jax.Array) -> jax.Array:
    """atan2 of a (2,) vector, ``fallback`` (rad) where it is zero (finite gradient)."""
    sq = jnp.sum(vec * vec)
    ok = sq > 0
    x = jnp.where(ok, vec[0], 1.0)
    y = jnp.where(ok, vec[1], 0.0)
    return jnp.where(ok, jnp.arctan2(y, x), fallback)


def heading_window(
    config: Config, params: Params, headings: jax.Array, heading_prev: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Evaluated fan positions (n_c,), their admissibility (n_c,), overflow flag.

    The same window as ``planner.evade``: ``Config.window_headings`` consecutive fan
    headings from the first admissible one (the full fan when it is None).
    """
    admissible = jnp.abs(wrap(headings - heading_prev)) <= params.heading_step_max
    n_fan = headings.shape[0]
    if config.window_headings is None:
        return jnp.arange(n_fan, dtype=jnp.int32), admissible, jnp.zeros((), bool)
    width = min(config.window_headings, n_fan)
    start = jnp.clip(jnp.argmax(admissible), 0, n_fan - width)
    index = (start + jnp.arange(width)).astype(jnp.int32)
    overflow = jnp.sum(admissible) > jnp.sum(admissible[index])
    return index, admissible[index], overflow


# --------------------------------------------------------------------------------------
# The soft planner step.


def soft_plan_step(
    config: Config,
    params: Params,
    temps: Temperatures,
    obs: Observation,
    memory: PlannerMemory,
    dt: ArrayLike,
) -> tuple[SoftPlan, PlannerMemory]:
    """Soft TTA-VO planning step (module docstring), one scenario.

    Args:
        config: static options (variant, extensions, grid, ``window_headings``).
        params: traced parameters (SPEC §4), differentiable.
        temps: temperatures of the relaxation.
        obs: the state seen at t.
        memory: L_tet^{t−Δt}, ψ_cmd^{t−Δt}, last valid e_UH.
        dt: () s.

    Returns:
        (SoftPlan, the memory for the next step).
    """
    obstacles = obs.obstacles
    usv_xy = obs.usv_position[:2]
    length_prev = memory.tether_length
    dtype = obs.usv_position.dtype

    # Algorithm 1, steps 1 and 5: LOS, separation, domains, soft risk set.
    v_nom, heading_nom, _ = los_nominal(
        obs.usv_position, obs.hrov_position, obs.route_direction, params
    )
    distance_3d = safe_norm(obs.hrov_position - obs.usv_position)
    e_uh, d_xy = separation(obs.usv_position, obs.hrov_position, memory.separation_dir)
    r_disc = planner_radius(config, params, obs, length_prev)
    r0, a, b, sd0 = obstacle_frames(obstacles, usv_xy)
    risk_logit, active = soft_risk(
        config, params, temps, obstacles, usv_xy, sd0, r_disc
    )

    def clearance(v):
        return velocity_clearance(config, params, obstacles, r0, a, b, sd0, r_disc, v)

    # Step 3: P(v_nom ∈ V_forb).
    log_ok_nom = log_not_forbidden(config, temps, clearance(v_nom), risk_logit, active)
    p_nom = -jnp.expm1(log_ok_nom)

    # Tether rule (eq. tether_update) as a mixture; c_xy with L_ava = released length.
    enabled = config.planner == "tta-vo"
    released = released_length(length_prev, params, dt)
    if enabled:
        trigger = jax.nn.sigmoid(
            (distance_3d - params.release_threshold * length_prev) / temps.release
        )
        p_release = p_nom * trigger
        # R_rec needs L_prev > L0; continuous there (the recovered length is L0).
        recovered = jnp.where(
            length_prev > params.tether_length_nominal,
            recovered_length(
                length_prev, params, dt, distance_3d, config.recovery_guard
            ),
            length_prev,
        )
        new_length = (
            p_release * released
            + (1.0 - p_nom) * recovered
            + (p_nom - p_release) * length_prev
        )
    else:
        p_release = jnp.zeros((), dtype)
        new_length = length_prev
    height = jnp.abs(obs.usv_position[2] - obs.hrov_position[2])
    c_xy = separation_rate_limit(released, height, d_xy, dt)

    # Step 4: candidate grid on the heading window, soft V_pre, V_tet, selection.
    headings = candidate_headings(config, params, heading_nom)
    index, admissible_h, overflow = heading_window(
        config, params, headings, memory.heading_cmd
    )
    velocities = candidate_velocities(headings[index], candidate_speeds(config, params))
    clear = clearance(velocities)  # (n_c, n_u, N)
    log_pre = log_not_forbidden(config, temps, clear, risk_logit, active)
    admissible = jnp.broadcast_to(admissible_h[:, None], log_pre.shape)
    log_pre = jnp.where(admissible, log_pre, -jnp.inf)
    excess = tether_excess(velocities, e_uh, obs.hrov_velocity, c_xy)
    log_pt = log_pre - jax.nn.softplus(excess / temps.tether)
    cost = selection_cost(params, velocities, v_nom, obs.usv_velocity)
    weight_sum = params.weight_tracking + params.weight_smoothness + params.weight_speed
    cost_scale = temps.cost * weight_sum
    # Softmin of J/(Σw) + κ·(−log s): infeasibility is priced, so it outweighs any
    # cost saving as the temperatures go to 0 (module docstring).
    price = FEASIBILITY_PRICE / temps.cost
    v_pre, _ = soft_select(price * log_pre - cost / cost_scale, velocities)
    none_pre = jnp.exp(log_none(log_pre))  # E_pre: V_pre = ∅

    if enabled:
        v_pt, _ = soft_select(price * log_pt - cost / cost_scale, velocities)
        none_pt = jnp.exp(log_none(log_pt))  # E_pt: V_pre ∩ V_tet = ∅
    else:
        v_pt, none_pt = v_pre, none_pre
    w_pre = (1.0 - p_release) * (1.0 - none_pre)  # kept tether, V_pre ≠ ∅
    w_pt = p_release * (1.0 - none_pt)  # released, V_pre ∩ V_tet ≠ ∅
    moving = w_pre * v_pre + w_pt * v_pt
    if enabled and config.tether_constraint == "soft":
        soft_cost = cost + SOFT_TETHER_WEIGHT * jnp.maximum(excess, 0.0)
        v_soft, _ = soft_select(price * log_pre - soft_cost / cost_scale, velocities)
        w_soft = p_release * jnp.maximum(none_pt - none_pre, 0.0)
        moving = moving + w_soft * v_soft
        p_empty = none_pre
    else:
        p_empty = (1.0 - p_release) * none_pre + p_release * none_pt

    # Emergency command (eq. select, third case; SPEC §3 ``emergency``).
    if config.emergency == "max-clearance":
        # Soft min over the risk set: out-of-risk slots are pushed NO_RISK_CLEARANCE
        # away (continuous in ρ; the hard min over I_risk as ρ → 0/1), plus a
        # sentinel row for an empty risk set.
        tau = temps.clearance
        rho = jnp.where(active, jax.nn.sigmoid(risk_logit), 0.0)
        shifted = clear + NO_RISK_CLEARANCE * (1.0 - rho)
        sentinel = jnp.full(clear.shape[:-1] + (1,), NO_RISK_CLEARANCE, dtype)
        shifted = jnp.concatenate([shifted, sentinel], axis=-1)
        worst = -tau * jax.nn.logsumexp(-shifted / tau, axis=-1)  # (n_c, n_u)
        score = (worst - MAX_CLEARANCE_TIE_WEIGHT * cost / weight_sum) / tau
        v_emergency, any_admissible = soft_select(
            jnp.where(admissible, score, -jnp.inf), velocities
        )
        p_stop_given_empty = jnp.where(any_admissible, 0.0, 1.0)
    else:
        v_emergency = jnp.zeros(2, dtype)
        p_stop_given_empty = jnp.ones((), dtype)

    evasive = moving + p_empty * v_emergency
    v_cmd = (1.0 - p_nom) * v_nom + p_nom * evasive
    p_stop = p_nom * p_empty * p_stop_given_empty
    direction = v_cmd + p_stop * unit(memory.heading_cmd)  # 1 m/s × P_stop
    heading_cmd = safe_heading(direction, memory.heading_cmd)
    speed_cmd = safe_norm(v_cmd)

    plan = SoftPlan(
        velocity_cmd=v_cmd,
        heading_cmd=heading_cmd,
        speed_cmd=speed_cmd,
        tether_length=new_length,
        velocity_nom=v_nom,
        p_forbidden_nom=p_nom,
        p_release=p_release,
        p_emergency=p_nom * p_empty,
        r_disc=r_disc,
        risk=jnp.where(active, jax.nn.sigmoid(risk_logit), 0.0),
        d_xy=d_xy,
        distance_3d=distance_3d,
        window_overflow=overflow,
    )
    return plan, PlannerMemory(new_length, heading_cmd, e_uh)


# --------------------------------------------------------------------------------------
# The differentiable rollout and the tuning objective.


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
    memory: PlannerMemory
    v_prev: jax.Array  # (2,) m/s, last command
    sums: jax.Array  # (5,) running sums of the TERMS
    m_tet_min: jax.Array  # () m
    d_bd_min: jax.Array  # () m
    emergency: jax.Array  # () Σ p_emergency
    overflow: jax.Array  # () int32 steps with a too small heading window


def _penalty(x: jax.Array, scale: float) -> jax.Array:
    return scale * jax.nn.softplus(-x / scale)


def soft_rollout(
    config: Config,
    params: Params,
    temps: Temperatures,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    objective: Objective = Objective(),
    record: bool = False,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Closed loop with :func:`soft_plan_step`, one scenario; differentiable.

    The step is wrapped in ``jax.checkpoint``: reverse mode stores one carry per step
    and recomputes the step's candidate grid, so memory stays bounded over thousands
    of steps. Vmap over scenarios outside (:func:`batch_objective`).

    Args:
        config: static options (size ``window_headings`` with ``rollout.windowed``).
        params, temps: traced.
        scenario: one encounter (``encounters.generate`` or ``scenarios.build``).
        n_steps: static K.
        model: static USV model.
        objective: static weights.
        record: static; also return the per-step ``trajectory`` (a dict of (K, …)
            arrays: p_usv, v_cmd, L_tet, p_forbidden_nom, p_release, p_emergency,
            d_xy, m_tet, d_bd) in the diagnostics.

    Returns:
        (objective J (), diagnostics: the five weighted TERMS, m_tet_min, d_bd_min,
        emergency (expected emergency steps), window_overflow_steps).
    """
    dt = scenario.dt
    dtype = scenario.usv_position.dtype
    route_dir = first_route_direction(scenario)
    heading0 = jnp.arctan2(route_dir[1], route_dir[0])
    usv0 = UsvState(
        scenario.usv_position, jnp.zeros(2, dtype), heading0, jnp.zeros((), dtype)
    )
    s = objective.penalty_scale
    inf = jnp.asarray(jnp.inf, dtype)
    carry0 = SoftCarry(
        usv=usv0,
        memory=PlannerMemory.initial(params, route_dir),
        v_prev=jnp.zeros(2, dtype),
        sums=jnp.zeros(len(TERMS), dtype),
        m_tet_min=inf,
        d_bd_min=inf,
        emergency=jnp.zeros((), dtype),
        overflow=jnp.zeros((), jnp.int32),
    )

    @jax.checkpoint
    def step(carry: SoftCarry, k: jax.Array) -> tuple[SoftCarry, Any]:
        t = k.astype(dtype) * dt
        obs, true_obs = observe(scenario, carry.usv, t, k)
        plan, memory = soft_plan_step(config, params, temps, obs, carry.memory, dt)
        if config.planner == "basic-vo":
            r_tether = tether_radius(config, params, obs, carry.memory.tether_length)
        else:
            r_tether = plan.r_disc
        m = step_metrics(
            obs.usv_position[:2],
            true_obs,
            r_tether,
            params.hull_radius,
            plan.tether_length,
            plan.distance_3d,
            plan.d_xy,
        )
        act = true_obs.active
        # Inactive slots hold +inf; replace before the penalty (finite gradients).
        d_bd = jnp.where(act, m.d_bd, 1e3)
        hull = jnp.where(act, m.hull, 1e3)
        dv = plan.velocity_cmd - carry.v_prev
        terms = jnp.stack(
            [
                (m.d_xy - objective.tracking_target) ** 2,
                _penalty(m.m_tet, s),
                jnp.sum(jnp.where(act, _penalty(d_bd, s), 0.0)),
                jnp.sum(jnp.where(act, _penalty(hull, s), 0.0)),
                jnp.where(k > 0, jnp.sum(dv * dv), 0.0) / (dt * dt),
            ]
        )
        usv = usv_step(model, carry.usv, plan.speed_cmd, plan.heading_cmd, scenario)
        rec = None
        if record:
            rec = {
                "p_usv": obs.usv_position,
                "v_cmd": plan.velocity_cmd,
                "L_tet": plan.tether_length,
                "p_forbidden_nom": plan.p_forbidden_nom,
                "p_release": plan.p_release,
                "p_emergency": plan.p_emergency,
                "d_xy": m.d_xy,
                "m_tet": m.m_tet,
                "d_bd": m.d_bd,
            }
        return (
            SoftCarry(
                usv=usv,
                memory=memory,
                v_prev=plan.velocity_cmd,
                sums=carry.sums + terms,
                m_tet_min=jnp.minimum(carry.m_tet_min, m.m_tet),
                d_bd_min=jnp.minimum(carry.d_bd_min, jnp.min(m.d_bd)),
                emergency=carry.emergency + plan.p_emergency,
                overflow=carry.overflow + plan.window_overflow.astype(jnp.int32),
            ),
            rec,
        )

    carry, traj = jax.lax.scan(step, carry0, jnp.arange(n_steps))
    weights = jnp.asarray(
        [
            objective.tracking,
            objective.tether,
            objective.domain,
            objective.hull,
            objective.smoothness,
        ],
        dtype,
    )
    weighted = weights * carry.sums / n_steps
    info = {name: weighted[i] for i, name in enumerate(TERMS)}
    info.update(
        m_tet_min=carry.m_tet_min,
        d_bd_min=carry.d_bd_min,
        emergency=carry.emergency,
        window_overflow_steps=carry.overflow,
    )
    if record:
        info["trajectory"] = traj
    return jnp.sum(weighted), info


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "model", "objective"))
def batch_objective(
    config: Config,
    params: Params,
    temps: Temperatures,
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
        soft_rollout, config, n_steps=n_steps, model=model, objective=objective
    )
    values, info = jax.vmap(run, in_axes=(None, None, 0))(params, temps, scenarios)
    return jnp.mean(values), info
