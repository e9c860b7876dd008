"""One TTA-VO planner step: Algorithm 1 with eq. (select), docs/method.md §3.

``plan_step`` is written for one scenario with N obstacle slots; vmap it over scenarios
and parameter points outside. The three variants of the paper's ablation and the
extensions of docs/method.md §3 share this one code path; static options pick the
branches at trace time.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.envelope import tether_radius
from ttavo_jax.core.geometry import safe_norm, wrap
from ttavo_jax.core.guidance import los_nominal
from ttavo_jax.core.tether import (
    released_length,
    separation,
    separation_rate_limit,
    update_length,
)
from ttavo_jax.core.types import (
    MODE_EMERGENCY,
    MODE_EVASIVE,
    MODE_NOMINAL,
    Config,
    Observation,
    Params,
    PlannerMemory,
    PlanOutput,
)
from ttavo_jax.planners.tta_vo.vo import (
    candidate_headings,
    candidate_speeds,
    candidate_velocities,
    fan_steps,
    forbidden,
    obstacle_frames,
    risk_set,
    velocity_clearance,
)

SOFT_TETHER_WEIGHT = 1000.0  # docs/method.md §3, tether_constraint = "soft"


def planner_radius(
    config: Config, params: Params, obs: Observation, tether_length: ArrayLike
) -> jax.Array:
    """(N,) m, the planner's r_disc: tether-aware, or r_fixed for basic-vo."""
    draft = obs.obstacles.draft
    if config.planner == "basic-vo":
        return jnp.broadcast_to(params.fixed_domain_radius, draft.shape).astype(
            draft.dtype
        )
    return tether_radius(config, params, obs, tether_length)


def selection_cost(
    params: Params, velocities: ArrayLike, v_nom: ArrayLike, v_usv: ArrayLike
) -> jax.Array:
    """(…) J(v) = w1‖v − v_nom‖² + w2‖v − v_USV,xy‖² + w3(‖v‖ − ‖v_nom‖)² (eq. select).

    w3 = ``weight_speed`` is the docs/method.md §3 extension (0 in the paper).
    """
    v = jnp.asarray(velocities)
    j = params.weight_tracking * jnp.sum((v - v_nom) ** 2, -1)
    j = j + params.weight_smoothness * jnp.sum((v - v_usv) ** 2, -1)
    return j + params.weight_speed * (safe_norm(v) - safe_norm(v_nom)) ** 2


def _argmin_where(mask: jax.Array, cost: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Flat index of the smallest cost among ``mask`` (first on ties) and any(mask)."""
    flat = jnp.where(mask, cost, jnp.inf).reshape(-1)
    return jnp.argmin(flat), jnp.any(mask)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Prelude:
    """The cheap part of a planner step: everything but the candidate grid.

    It decides whether v_nom is safe (mode 0); only when it is not does the step need
    the grid (:func:`evade`). Attributes are per scenario; N obstacle slots.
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
    in_risk: jax.Array  # (N,) bool
    nominal_safe: jax.Array  # () bool
    tether_length: jax.Array  # () m, L_tet^t
    release: jax.Array  # () bool
    c_xy: jax.Array  # () m/s


def prelude(
    config: Config,
    params: Params,
    obs: Observation,
    memory: PlannerMemory,
    dt: ArrayLike,
) -> Prelude:
    """LOS, domains, risk set, v_nom ∈ V_forb?, tether rule (Algorithm 1, 1, 3-5)."""
    obstacles = obs.obstacles
    usv_xy = obs.usv_position[:2]
    tether_length = memory.tether_length
    v_nom, heading_nom, _ = los_nominal(
        obs.usv_position, obs.hrov_position, obs.route_direction, params
    )
    distance_3d = safe_norm(obs.hrov_position - obs.usv_position)
    e_uh, d_xy = separation(obs.usv_position, obs.hrov_position, memory.separation_dir)
    r_disc = planner_radius(config, params, obs, tether_length)
    r0, a, b, sd0 = obstacle_frames(obstacles, usv_xy)
    in_risk = risk_set(config, params, obstacles, usv_xy, sd0, r_disc)
    clear_nom = velocity_clearance(
        config, params, obstacles, r0, a, b, sd0, r_disc, v_nom
    )
    nominal_safe = ~forbidden(config, clear_nom, in_risk)
    # eq. tether_update, and c_xy of eq. tether_velocity with L_ava = released length.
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
    return Prelude(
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
        in_risk,
        nominal_safe,
        new_length,
        release,
        c_xy,
    )


def heading_window(
    config: Config, params: Params, headings: jax.Array, heading_prev: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The evaluated part of the heading fan, for the hard and the soft planner.

    V_adm's heading condition is |wrap(ψ − ψ_cmd_prev)| ≤ Δψ_max. With
    ``config.window_headings = None`` the whole fan is evaluated; otherwise the
    ``window_headings`` consecutive fan headings starting at the first admissible one
    (the admissible headings are contiguous on the fan, which spans < 2π − 2Δψ_max).
    Every admissible heading is among them when the window is sized by
    :func:`window_size`; fan order is kept, so the selection and its tie-breaking are
    those of the full fan.

    Args:
        config: static ``window_headings``.
        params: ``heading_step_max`` () rad.
        headings: (n_h,) rad, the fan (``vo.candidate_headings``).
        heading_prev: () rad, ψ_cmd^{t−Δt}.

    Returns:
        (fan positions (n_c,) int32, their admissibility (n_c,) bool, () bool overflow:
        some admissible heading is outside the window).
    """
    admissible = jnp.abs(wrap(headings - heading_prev)) <= params.heading_step_max
    n_fan = headings.shape[0]
    if config.window_headings is None:
        return jnp.arange(n_fan, dtype=jnp.int32), admissible, jnp.zeros((), bool)
    width = min(config.window_headings, n_fan)
    start = jnp.clip(jnp.argmax(admissible), 0, n_fan - width)
    index = (start + jnp.arange(width)).astype(jnp.int32)
    window = jax.lax.dynamic_slice(admissible, (start,), (width,))  # = [index]
    overflow = jnp.sum(admissible) > jnp.sum(window)
    return index, window, overflow


def window_candidates(
    config: Config, params: Params, heading_nom: jax.Array, heading_prev: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The candidate grid on :func:`heading_window` (Algorithm 1, step 4).

    Args:
        heading_nom: () rad, ψ_nom (the fan starts there, docs/method.md §3, step 2).
        heading_prev: () rad, ψ_cmd^{t−Δt}.

    Returns:
        (velocities (n_c, n_u, 2) m/s, fan positions (n_c,) int32, admissible
        headings (n_c,) bool, () bool window overflow).
    """
    headings = candidate_headings(config, params, heading_nom)
    index, admissible, overflow = heading_window(config, params, headings, heading_prev)
    # headings[index], recomputed (the same operations): cheaper than a gather.
    steps = jax.lax.dynamic_slice(fan_steps(config), (index[0],), index.shape)
    window = heading_nom - steps * jnp.deg2rad(params.heading_resolution_deg)
    velocities = candidate_velocities(window, candidate_speeds(config, params))
    return velocities, index, admissible, overflow


def window_components(
    config: Config, params: Params, heading_nom: jax.Array, heading_prev: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """:func:`window_candidates` with the velocities as flat components.

    Returns:
        (v_x (n_c·n_u,) m/s, v_y (n_c·n_u,) m/s, heading-major like the grid; fan
        positions, admissible headings, overflow as :func:`window_candidates`).
        Candidates flat on the last axis keep XLA's CPU code vectorised.
    """
    velocities, index, admissible, overflow = window_candidates(
        config, params, heading_nom, heading_prev
    )
    flat = velocities.reshape(-1, 2)
    return flat[:, 0], flat[:, 1], index, admissible, overflow


def command_heading(velocity: jax.Array, fallback: jax.Array) -> jax.Array:
    """() rad, atan2 of a (2,) command; ``fallback`` (ψ_cmd_prev) where it is zero.

    A stop keeps the previous heading command (eq. select). Double where: the
    gradient is finite at zero (the soft planner differentiates through it).
    """
    sq = jnp.sum(velocity * velocity)
    ok = sq > 0
    x = jnp.where(ok, velocity[0], 1.0)
    y = jnp.where(ok, velocity[1], 0.0)
    return jnp.where(ok, jnp.arctan2(y, x), fallback)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Evasion:
    """Result of the candidate search (used when v_nom ∈ V_forb).

    Attributes:
        velocity: (2,) m/s, argmin J over V_safe, or the emergency command.
        has_choice: () bool, V_safe (or the soft-tether set) is non-empty.
        forbidden: (n_c, n_u) bool, V_forb on the evaluated headings.
        heading_index: (n_c,) int32, fan position of each evaluated heading.
        window_overflow: () bool, more admissible headings than evaluated slots.
        pre_empty: () bool, V_pre = V_adm ∖ V_forb is empty (diagnostics: tells "V_tet
            emptied V_safe" from "no admissible candidate clears the obstacles").
    """

    velocity: jax.Array
    has_choice: jax.Array
    forbidden: jax.Array
    heading_index: jax.Array
    window_overflow: jax.Array
    pre_empty: jax.Array


def evade(
    config: Config,
    params: Params,
    obs: Observation,
    memory: PlannerMemory,
    pre: Prelude,
) -> Evasion:
    """Candidate grid, V_adm, V_pre, V_safe and eq. (select) (Algorithm 1, step 4).

    The grid is evaluated on :func:`heading_window` only (the rest of the fan is
    outside V_adm); ``window_overflow`` reports a too small window (the caller sizes
    it from the parameters, see :func:`window_size`).
    """
    window = window_components(config, params, pre.heading_nom, memory.heading_cmd)
    velocities = jnp.stack(window[:2], -1)
    clear = velocity_clearance(
        config,
        params,
        obs.obstacles,
        pre.r0,
        pre.a,
        pre.b,
        pre.sd0,
        pre.r_disc,
        velocities,
    )
    forb = forbidden(config, clear, pre.in_risk)  # (n_c·n_u,)
    worst = None
    if config.emergency == "max-clearance":
        worst = jnp.min(jnp.where(pre.in_risk, clear, jnp.inf), axis=-1)
    return select(config, params, obs, pre, window, forb, worst)


def _flat_excess(vx, vy, separation_dir, hrov_velocity, c_xy):
    """``tether.tether_excess`` of candidates given by components (M,)."""
    ex, ey = separation_dir[0], separation_dir[1]
    return (vx - hrov_velocity[0]) * ex + (vy - hrov_velocity[1]) * ey - c_xy


def _flat_cost(params, vx, vy, v_nom, v_usv):
    """:func:`selection_cost` of candidates given by components (M,)."""
    dx, dy = vx - v_nom[0], vy - v_nom[1]
    j = params.weight_tracking * (dx * dx + dy * dy)
    dx, dy = vx - v_usv[0], vy - v_usv[1]
    j = j + params.weight_smoothness * (dx * dx + dy * dy)
    sq = vx * vx + vy * vy
    ok = sq > 0
    speed = jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)
    return j + params.weight_speed * (speed - safe_norm(v_nom)) ** 2


def select(
    config: Config,
    params: Params,
    obs: Observation,
    pre: Prelude,
    window: tuple[jax.Array, jax.Array, jax.Array, jax.Array],
    forb: jax.Array,
    worst: jax.Array | None,
) -> Evasion:
    """V_adm, V_pre, V_safe and eq. (select) from V_forb on the window.

    Args:
        window: :func:`window_components` of this step.
        forb: (n_c·n_u,) bool, V_forb on the window.
        worst: (n_c·n_u,) m, the smallest clearance over I_risk, only for
            ``emergency = "max-clearance"`` (else None).
    """
    vx, vy, index, admissible_h, overflow = window
    shape = (index.shape[0], vx.shape[0] // index.shape[0])
    admissible = jnp.broadcast_to(admissible_h[:, None], shape).reshape(-1)
    pre_set = admissible & ~forb
    excess = _flat_excess(vx, vy, pre.separation_dir, obs.hrov_velocity, pre.c_xy)
    safe = jnp.where(pre.release, pre_set & (excess <= 0), pre_set)
    cost = _flat_cost(params, vx, vy, pre.v_nom, obs.usv_velocity)
    choice = safe
    if config.tether_constraint == "soft":
        soft = pre.release & jnp.any(pre_set) & ~jnp.any(safe)
        choice = jnp.where(soft, pre_set, safe)
        cost = cost + jnp.where(
            soft, SOFT_TETHER_WEIGHT * jnp.maximum(excess, 0.0), 0.0
        )
    best, has_choice = _argmin_where(choice, cost)
    flat_v = jnp.stack([vx, vy], -1)
    velocity = flat_v[best]

    # Emergency command (eq. select, third case; docs/method.md §3 ``emergency``).
    v_emergency = jnp.zeros(2, flat_v.dtype)
    if config.emergency == "max-clearance":
        score = jnp.where(admissible, worst, -jnp.inf)
        ties = admissible & (score >= jnp.max(score))
        tie_index, any_admissible = _argmin_where(ties, cost)
        v_emergency = jnp.where(any_admissible, flat_v[tie_index], v_emergency)
    velocity = jnp.where(has_choice, velocity, v_emergency)
    return Evasion(
        velocity, has_choice, forb.reshape(shape), index, overflow, ~jnp.any(pre_set)
    )


def finish(
    pre: Prelude,
    evasion_velocity: jax.Array,
    has_choice: jax.Array,
    memory: PlannerMemory,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, PlannerMemory]:
    """Mode, command and the next memory (eq. select; Algorithm 1, step 6).

    Returns:
        (v_cmd (2,), ψ_cmd (), u_cmd (), mode () int32, next memory).
    """
    mode = jnp.where(
        pre.nominal_safe,
        MODE_NOMINAL,
        jnp.where(has_choice, MODE_EVASIVE, MODE_EMERGENCY),
    ).astype(jnp.int32)
    v_cmd = jnp.where(pre.nominal_safe, pre.v_nom, evasion_velocity)
    speed_cmd = safe_norm(v_cmd)
    heading_cmd = command_heading(v_cmd, memory.heading_cmd)
    memory = PlannerMemory(pre.tether_length, heading_cmd, pre.separation_dir)
    return v_cmd, heading_cmd, speed_cmd, mode, memory


@functools.partial(jax.jit, static_argnames="config")
def plan_step(
    config: Config,
    params: Params,
    obs: Observation,
    memory: PlannerMemory,
    dt: ArrayLike,
) -> tuple[PlanOutput, PlannerMemory]:
    """TTA-VO planning step (Algorithm 1, docs/method.md §3).

    Args:
        config: static options (grid sizes, variant, extensions).
        params: traced parameters (docs/method.md §4).
        obs: the state seen at t.
        memory: L_tet^{t−Δt}, ψ_cmd^{t−Δt}, last valid e_UH.
        dt: () s, planning period Δt.

    Returns:
        (PlanOutput, the memory for the next step).
    """
    pre = prelude(config, params, obs, memory, dt)
    ev = evade(config, params, obs, memory, pre)
    v_cmd, heading_cmd, speed_cmd, mode, next_memory = finish(
        pre, ev.velocity, ev.has_choice, memory
    )
    out = PlanOutput(
        velocity_cmd=v_cmd,
        heading_cmd=heading_cmd,
        speed_cmd=speed_cmd,
        tether_length=pre.tether_length,
        mode=mode,
        release=pre.release,
        r_disc=pre.r_disc,
        forbidden=ev.forbidden,
        velocity_nom=pre.v_nom,
        in_risk=pre.in_risk,
        overstretched=memory.tether_length <= pre.distance_3d,
        heading_index=ev.heading_index,
        window_overflow=ev.window_overflow,
    )
    return out, next_memory


def window_size(params: Params) -> int:
    """Evaluated-heading slots that cover every admissible heading for ``params``.

    Admissible headings lie in a window of width 2Δψ_max on a fan of step Δψ_res, so
    at most ⌊2Δψ_max/Δψ_res⌋ + 1 of them; one more slot absorbs round-off. Host-side:
    ``params`` must be concrete (any leading batch axes: the worst case is used).
    """
    import numpy as np

    step = np.deg2rad(np.asarray(params.heading_resolution_deg, dtype=np.float64))
    width = np.asarray(params.heading_step_max, dtype=np.float64)
    return int(np.floor(2 * np.max(width) / np.min(step))) + 2
