"""A differentiable relaxation of the TTA-VO planner step, and a differentiable rollout.

The hard planner (``planner.plan_step``) decides with boolean masks and an argmin over
the candidate grid: its command is piecewise constant in the parameters, so it has no
useful gradient. :func:`soft_plan_step` replaces every decision of Algorithm 1 by a
probability and every selection by a weighted mean; each temperature of
:class:`Temperatures` controls one relaxation, and as all of them go to 0 the soft step
converges to the hard one on states that are not borderline (tests/core/test_soft.py):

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

The differentiable closed loop and the tuning objective built on this step are in
:mod:`ttavo_jax.core.soft_rollout`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, unit
from ttavo_jax.core.guidance import los_nominal
from ttavo_jax.core.tether import (
    recovered_length,
    released_length,
    separation,
    separation_rate_limit,
    tether_excess,
)
from ttavo_jax.core.types import Config, Observation, Params, PlannerMemory
from ttavo_jax.planners.tta_vo.planner import (
    SOFT_TETHER_WEIGHT,
    command_heading,
    planner_radius,
    selection_cost,
    window_candidates,
)
from ttavo_jax.planners.tta_vo.vo import obstacle_frames, velocity_clearance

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


# --------------------------------------------------------------------------------------
# The soft planner step.


def soft_tether_rule(
    config: Config,
    params: Params,
    temps: Temperatures,
    obs: Observation,
    length_prev: jax.Array,
    p_nom: jax.Array,
    distance_3d: jax.Array,
    d_xy: jax.Array,
    dt: ArrayLike,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Soft eq. tether_update (a mixture of its branches), c_xy (eq. tether_velocity).

    Args:
        obs: the state seen at t (the heights of the USV and the HROV).
        length_prev: () m, L_prev.
        p_nom: () P(v_nom ∈ V_forb).
        distance_3d, d_xy: () m, d_UH and its horizontal part.
        dt: () s.

    Returns:
        (P(release) (), L_tet^t () m, c_xy () m/s with L_ava = the released length).
    """
    released = released_length(length_prev, params, dt)
    height = jnp.abs(obs.usv_position[2] - obs.hrov_position[2])
    if config.planner != "tta-vo":
        p_release = jnp.zeros((), distance_3d.dtype)
        return p_release, length_prev, separation_rate_limit(released, height, d_xy, dt)
    trigger = jax.nn.sigmoid(
        (distance_3d - params.release_threshold * length_prev) / temps.release
    )
    p_release = p_nom * trigger
    # R_rec needs L_prev > L0; continuous there (the recovered length is L0).
    recovered = jnp.where(
        length_prev > params.tether_length_nominal,
        recovered_length(length_prev, params, dt, distance_3d, config.recovery_guard),
        length_prev,
    )
    new_length = (
        p_release * released
        + (1.0 - p_nom) * recovered
        + (p_nom - p_release) * length_prev
    )
    return p_release, new_length, separation_rate_limit(released, height, d_xy, dt)


def soft_selection(
    config: Config,
    temps: Temperatures,
    velocities: jax.Array,
    log_pre: jax.Array,
    excess: jax.Array,
    cost: jax.Array,
    weight_sum: jax.Array,
    p_release: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Soft eq. (select) over V_pre and V_pre ∩ V_tet, blended by P(release).

    Args:
        velocities: (n_c, n_u, 2) m/s, the candidates on the heading window.
        log_pre: (n_c, n_u) log P(v ∈ V_pre) (−inf outside V_adm).
        excess: (n_c, n_u) m/s, V_tet excess (``tether.tether_excess``).
        cost: (n_c, n_u) J(v) (``planner.selection_cost``).
        weight_sum: () w1 + w2 + w3.
        p_release: () P(release).

    Returns:
        (the moving part of the evasive command (2,) m/s, P(V_safe = ∅) ()).
    """
    enabled = config.planner == "tta-vo"
    log_pt = log_pre - jax.nn.softplus(excess / temps.tether)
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
        return moving + w_soft * v_soft, none_pre
    return moving, (1.0 - p_release) * none_pre + p_release * none_pt


def soft_emergency(
    config: Config,
    temps: Temperatures,
    clear: jax.Array,
    risk_logit: jax.Array,
    active: jax.Array,
    admissible: jax.Array,
    cost: jax.Array,
    weight_sum: jax.Array,
    velocities: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Soft emergency command (eq. select, third case; docs/method.md §3 ``emergency``).

    Args:
        clear: (n_c, n_u, N) m, VO clearances of the candidates.
        risk_logit, active: (N,), :func:`soft_risk`.
        admissible: (n_c, n_u) bool, V_adm.
        cost, weight_sum, velocities: as in :func:`soft_selection`.

    Returns:
        (v_emergency (2,) m/s, P(stop | V_safe = ∅) ()).
    """
    dtype = clear.dtype
    if config.emergency != "max-clearance":
        return jnp.zeros(2, dtype), jnp.ones((), dtype)
    # Soft min over the risk set: out-of-risk slots are pushed NO_RISK_CLEARANCE
    # away (continuous in ρ; the hard min over I_risk as ρ → 0/1), plus a sentinel
    # row for an empty risk set.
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
    return v_emergency, jnp.where(any_admissible, 0.0, 1.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SoftPrelude:
    """Everything of a soft step but the candidate grid (cf. ``planner.Prelude``).

    Attributes are per scenario, N obstacle slots.
    """

    v_nom: jax.Array  # (2,) m/s
    heading_nom: jax.Array  # () rad
    d_xy: jax.Array  # () m
    distance_3d: jax.Array  # () m
    separation_dir: jax.Array  # (2,) e_UH
    r_disc: jax.Array  # (N,) m
    r0: jax.Array  # (N, 2) m, USV in each obstacle frame
    a: jax.Array  # (N,) m
    b: jax.Array  # (N,) m
    sd0: jax.Array  # (N,) m, sd(p_USV, D_obs)
    risk_logit: jax.Array  # (N,) z_i, ρ_i = σ(z_i)
    active: jax.Array  # (N,) bool
    p_nom: jax.Array  # () P(v_nom ∈ V_forb)
    p_release: jax.Array  # () P(release)
    tether_length: jax.Array  # () m, the blended L_tet^t
    c_xy: jax.Array  # () m/s


def soft_clearance(
    config: Config, params: Params, obs: Observation, pre: SoftPrelude, v: ArrayLike
) -> jax.Array:
    """(…, N) m, ``vo.velocity_clearance`` of velocities (…, 2) m/s."""
    return velocity_clearance(
        config,
        params,
        obs.obstacles,
        pre.r0,
        pre.a,
        pre.b,
        pre.sd0,
        pre.r_disc,
        v,
    )


def soft_prelude(
    config: Config,
    params: Params,
    temps: Temperatures,
    obs: Observation,
    memory: PlannerMemory,
    dt: ArrayLike,
) -> SoftPrelude:
    """LOS, domains, soft risk set, P(v_nom ∈ V_forb), tether rule (steps 1, 3, 5)."""
    obstacles = obs.obstacles
    usv_xy = obs.usv_position[:2]
    length_prev = memory.tether_length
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
    clear_nom = velocity_clearance(
        config, params, obstacles, r0, a, b, sd0, r_disc, v_nom
    )
    log_ok_nom = log_not_forbidden(config, temps, clear_nom, risk_logit, active)
    p_nom = -jnp.expm1(log_ok_nom)
    p_release, new_length, c_xy = soft_tether_rule(
        config, params, temps, obs, length_prev, p_nom, distance_3d, d_xy, dt
    )
    return SoftPrelude(
        v_nom,
        heading_nom,
        d_xy,
        distance_3d,
        e_uh,
        r_disc,
        r0,
        a,
        b,
        sd0,
        risk_logit,
        active,
        p_nom,
        p_release,
        new_length,
        c_xy,
    )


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
        params: traced parameters (docs/method.md §4), differentiable.
        temps: temperatures of the relaxation.
        obs: the state seen at t.
        memory: L_tet^{t−Δt}, ψ_cmd^{t−Δt}, last valid e_UH.
        dt: () s.

    Returns:
        (SoftPlan, the memory for the next step).
    """
    pre = soft_prelude(config, params, temps, obs, memory, dt)
    p_nom, p_release = pre.p_nom, pre.p_release
    # Step 4: candidate grid on the heading window, soft V_pre, V_tet, selection.
    velocities, _, admissible_h, overflow = window_candidates(
        config, params, pre.heading_nom, memory.heading_cmd
    )
    clear = soft_clearance(config, params, obs, pre, velocities)  # (n_c, n_u, N)
    log_pre = log_not_forbidden(config, temps, clear, pre.risk_logit, pre.active)
    admissible = jnp.broadcast_to(admissible_h[:, None], log_pre.shape)
    log_pre = jnp.where(admissible, log_pre, -jnp.inf)
    excess = tether_excess(velocities, pre.separation_dir, obs.hrov_velocity, pre.c_xy)
    cost = selection_cost(params, velocities, pre.v_nom, obs.usv_velocity)
    weight_sum = params.weight_tracking + params.weight_smoothness + params.weight_speed
    moving, p_empty = soft_selection(
        config, temps, velocities, log_pre, excess, cost, weight_sum, p_release
    )
    v_emergency, p_stop_given_empty = soft_emergency(
        config,
        temps,
        clear,
        pre.risk_logit,
        pre.active,
        admissible,
        cost,
        weight_sum,
        velocities,
    )

    v_cmd = (1.0 - p_nom) * pre.v_nom + p_nom * (moving + p_empty * v_emergency)
    p_stop = p_nom * p_empty * p_stop_given_empty
    direction = v_cmd + p_stop * unit(memory.heading_cmd)  # 1 m/s × P_stop
    heading_cmd = command_heading(direction, memory.heading_cmd)
    plan = SoftPlan(
        velocity_cmd=v_cmd,
        heading_cmd=heading_cmd,
        speed_cmd=safe_norm(v_cmd),
        tether_length=pre.tether_length,
        velocity_nom=pre.v_nom,
        p_forbidden_nom=p_nom,
        p_release=p_release,
        p_emergency=p_nom * p_empty,
        r_disc=pre.r_disc,
        risk=jnp.where(pre.active, jax.nn.sigmoid(pre.risk_logit), 0.0),
        d_xy=pre.d_xy,
        distance_3d=pre.distance_3d,
        window_overflow=overflow,
    )
    return plan, PlannerMemory(pre.tether_length, heading_cmd, pre.separation_dir)
