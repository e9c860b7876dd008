"""One TTA-VO planner step: Algorithm 1 with eq. (select), SPEC §3.

``plan_step`` is written for one scenario with N obstacle slots; vmap it over scenarios
and parameter points outside. The three variants of the paper's ablation and the SPEC §3
extensions share this one code path; static options pick the branches at trace time.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.envelope import disc_radius
from ttavo_jax.geometry import safe_norm, wrap
from ttavo_jax.guidance import los_nominal
from ttavo_jax.tether import (
    released_length,
    separation,
    separation_rate_limit,
    tether_excess,
    update_length,
)
from ttavo_jax.types import (
    MODE_EMERGENCY,
    MODE_EVASIVE,
    MODE_NOMINAL,
    Config,
    Observation,
    Params,
    PlannerMemory,
    PlanOutput,
)
from ttavo_jax.vo import (
    candidate_grid,
    forbidden,
    obstacle_frames,
    risk_set,
    velocity_clearance,
)

SOFT_TETHER_WEIGHT = 1000.0  # SPEC §3, tether_constraint = "soft"


def planner_radius(
    config: Config, params: Params, obs: Observation, tether_length: ArrayLike
) -> jax.Array:
    """(N,) m, the planner's r_disc: tether-aware (tta-vo, planar-vo) or r_fixed (basic-vo)."""
    draft = obs.obstacles.draft
    if config.planner == "basic-vo":
        return jnp.broadcast_to(params.fixed_domain_radius, draft.shape).astype(
            draft.dtype
        )
    return tether_radius(config, params, obs, tether_length)


def tether_radius(
    config: Config, params: Params, obs: Observation, tether_length: ArrayLike
) -> jax.Array:
    """(N,) m, tether-aware r_disc,i from L_prev and the current foci (eq. tether_domain)."""
    return disc_radius(
        obs.usv_position,
        obs.hrov_position,
        tether_length,
        obs.obstacles.draft,
        params.sampling_margin,
        params.usv_safety_radius,
        n_layers=config.depth_layers,
        n_theta=config.boundary_samples,
        mode=config.envelope_mode,
    )


def selection_cost(
    params: Params, velocities: ArrayLike, v_nom: ArrayLike, v_usv: ArrayLike
) -> jax.Array:
    """(…) J(v) = w1‖v − v_nom‖² + w2‖v − v_USV,xy‖² + w3(‖v‖ − ‖v_nom‖)² (eq. select).

    w3 = ``weight_speed`` is the SPEC §3 extension (0 in the paper).
    """
    v = jnp.asarray(velocities)
    j = params.weight_tracking * jnp.sum((v - v_nom) ** 2, -1)
    j = j + params.weight_smoothness * jnp.sum((v - v_usv) ** 2, -1)
    return j + params.weight_speed * (safe_norm(v) - safe_norm(v_nom)) ** 2


def _argmin_where(mask: jax.Array, cost: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Flat index of the smallest cost among ``mask`` (first on ties) and any(mask)."""
    flat = jnp.where(mask, cost, jnp.inf).reshape(-1)
    return jnp.argmin(flat), jnp.any(mask)


@functools.partial(jax.jit, static_argnames="config")
def plan_step(
    config: Config,
    params: Params,
    obs: Observation,
    memory: PlannerMemory,
    dt: ArrayLike,
) -> tuple[PlanOutput, PlannerMemory]:
    """TTA-VO planning step (Algorithm 1, SPEC §3).

    Args:
        config: static options (grid sizes, variant, extensions).
        params: traced parameters (SPEC §4).
        obs: the state seen at t.
        memory: L_tet^{t−Δt}, ψ_cmd^{t−Δt}, last valid e_UH.
        dt: () s, planning period Δt.

    Returns:
        (PlanOutput, the memory for the next step).
    """
    obstacles = obs.obstacles
    usv_xy = obs.usv_position[:2]
    tether_length = memory.tether_length
    v_nom, heading_nom, speed_nom = los_nominal(
        obs.usv_position, obs.hrov_position, obs.route_direction, params
    )
    distance_3d = safe_norm(obs.hrov_position - obs.usv_position)
    e_uh, d_xy = separation(obs.usv_position, obs.hrov_position, memory.separation_dir)

    # Step 1: domains and V_forb over the risk set.
    r_disc = planner_radius(config, params, obs, tether_length)
    r0, a, b, sd0 = obstacle_frames(obstacles, usv_xy)
    in_risk = risk_set(config, params, obstacles, usv_xy, sd0, r_disc)
    headings, _, velocities = candidate_grid(config, params, heading_nom)
    clear_grid = velocity_clearance(
        config, params, obstacles, r0, a, b, sd0, r_disc, velocities
    )
    clear_nom = velocity_clearance(
        config, params, obstacles, r0, a, b, sd0, r_disc, v_nom
    )
    forb = forbidden(config, clear_grid, in_risk)  # (n_h, n_u)
    nominal_safe = ~forbidden(config, clear_nom, in_risk)

    # Step 2: V_adm (heading window; speeds are in range by construction) and V_pre.
    window = jnp.abs(wrap(headings - memory.heading_cmd)) <= params.heading_step_max
    admissible = jnp.broadcast_to(window[:, None], forb.shape)
    pre = admissible & ~forb

    # Steps 3-4: tether rule (eq. tether_update) and V_tet (eq. tether_velocity).
    new_length, release, _ = update_length(
        tether_length,
        params,
        dt,
        nominal_safe,
        distance_3d,
        enabled=config.planner == "tta-vo",
        guard=config.recovery_guard,
    )
    height = jnp.abs(obs.usv_position[2] - obs.hrov_position[2])
    c_xy = separation_rate_limit(
        released_length(tether_length, params, dt), height, d_xy, dt
    )
    excess = tether_excess(velocities, e_uh, obs.hrov_velocity, c_xy)
    safe = jnp.where(release, pre & (excess <= 0), pre)
    cost = selection_cost(params, velocities, v_nom, obs.usv_velocity)
    choice = safe
    if config.tether_constraint == "soft":
        soft = release & jnp.any(pre) & ~jnp.any(safe)
        choice = jnp.where(soft, pre, safe)
        cost = cost + jnp.where(
            soft, SOFT_TETHER_WEIGHT * jnp.maximum(excess, 0.0), 0.0
        )
    index, has_choice = _argmin_where(choice, cost)
    flat_v = velocities.reshape(-1, 2)
    v_evasive = flat_v[index]

    # Emergency command (eq. select, third case; SPEC §3 ``emergency`` extension).
    v_emergency = jnp.zeros(2, v_nom.dtype)
    if config.emergency == "max-clearance":
        worst = jnp.min(jnp.where(in_risk, clear_grid, jnp.inf), axis=-1)
        score = jnp.where(admissible, worst, -jnp.inf)
        best = jnp.max(score)
        ties = admissible & (score >= best)
        tie_index, any_admissible = _argmin_where(ties, cost)
        v_emergency = jnp.where(any_admissible, flat_v[tie_index], v_emergency)

    mode = jnp.where(
        nominal_safe, MODE_NOMINAL, jnp.where(has_choice, MODE_EVASIVE, MODE_EMERGENCY)
    ).astype(jnp.int32)
    v_cmd = jnp.where(
        nominal_safe, v_nom, jnp.where(has_choice, v_evasive, v_emergency)
    )

    # Step 6: command conversion.
    speed_cmd = safe_norm(v_cmd)
    heading_cmd = jnp.where(
        speed_cmd > 0, jnp.arctan2(v_cmd[1], v_cmd[0]), memory.heading_cmd
    )
    out = PlanOutput(
        velocity_cmd=v_cmd,
        heading_cmd=heading_cmd,
        speed_cmd=speed_cmd,
        tether_length=new_length,
        mode=mode,
        release=release,
        r_disc=r_disc,
        forbidden=forb,
        velocity_nom=v_nom,
        in_risk=in_risk,
        overstretched=tether_length <= distance_3d,
    )
    return out, PlannerMemory(new_length, heading_cmd, e_uh)
