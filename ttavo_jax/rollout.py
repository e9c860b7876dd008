"""Closed-loop simulation as ``lax.scan`` over time (SPEC §5).

Each step k (t_k = kΔt): the planner sees the state at t_k, then the USV, the HROV and
the obstacles move by Δt. Written for one scenario; vmap over scenarios and parameter
points outside (``ttavo_jax.sweep``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ttavo_jax.geometry import safe_norm, unit
from ttavo_jax.metrics import RunMetrics, step_metrics
from ttavo_jax.planner import plan_step, tether_radius
from ttavo_jax.types import Config, Observation, Params, PlannerMemory, Scenario
from ttavo_jax.vehicles import (
    UsvState,
    first_route_direction,
    hrov_at,
    obstacles_at,
    usv_step,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Recorded steps, K along the leading axis; names as the SPEC §7 ``.npz`` file.

    Index k is the state the planner saw at step k, and its decision.
    """

    t: jax.Array  # (K,) s
    p_usv: jax.Array  # (K, 3) m
    v_usv: jax.Array  # (K, 2) m/s, velocity at t_k
    p_hrov: jax.Array  # (K, 3) m
    v_hrov: jax.Array  # (K, 2) m/s
    route_dir: jax.Array  # (K, 2) HROV route direction at t_k
    p_obs: jax.Array  # (K, N, 3) m, true
    v_obs: jax.Array  # (K, N, 2) m/s, true
    p_obs_seen: jax.Array  # (K, N, 3) m, as seen by the planner (noise)
    v_obs_seen: jax.Array  # (K, N, 2) m/s, as seen by the planner (noise)
    psi_obs: jax.Array  # (K, N) rad
    v_nom: jax.Array  # (K, 2) m/s
    v_cmd: jax.Array  # (K, 2) m/s
    psi_cmd: jax.Array  # (K,) rad
    mode: jax.Array  # (K,) int32
    release: jax.Array  # (K,) bool
    L_tet: jax.Array  # (K,) m, after the update
    r_disc: jax.Array  # (K, N) m, the planner's radius
    r_tether: jax.Array  # (K, N) m, the tether-aware radius (metrics)
    d_bd: jax.Array  # (K, N) m
    hull: jax.Array  # (K, N) m, sd − r_hull
    m_tet: jax.Array  # (K,) m
    d_xy: jax.Array  # (K,) m
    in_risk: jax.Array  # (K, N) bool


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    usv: UsvState
    memory: PlannerMemory
    metrics: RunMetrics


def initial_carry(params: Params, scenario: Scenario) -> Carry:
    """USV at rest heading along the route; planner memory per SPEC §4."""
    route_dir = first_route_direction(scenario)
    dtype = scenario.usv_position.dtype
    heading = jnp.arctan2(route_dir[1], route_dir[0])
    usv = UsvState(
        scenario.usv_position, jnp.zeros(2, dtype), heading, jnp.zeros((), dtype)
    )
    memory = PlannerMemory.initial(params, route_dir)
    n = scenario.obstacles.length.shape[0]
    return Carry(usv, memory, RunMetrics.empty(n, dtype))


def observe(scenario: Scenario, usv: UsvState, t: jax.Array, k: jax.Array):
    """True obstacles at t, and the planner's observation (with obstacle noise)."""
    hrov_p, hrov_v, route_dir = hrov_at(scenario, t)
    true_obs = obstacles_at(scenario.obstacles, t)
    key = jax.random.fold_in(jax.random.wrap_key_data(scenario.noise_key), k)
    noise = jax.random.normal(
        key, true_obs.position.shape[:-1] + (4,), usv.position.dtype
    )
    sigma_p, sigma_v = scenario.obstacle_noise[0], scenario.obstacle_noise[1]
    seen_xy = true_obs.position[:, :2] + sigma_p * noise[:, :2]
    seen_position = jnp.concatenate([seen_xy, true_obs.position[:, 2:]], axis=-1)
    seen = dataclasses.replace(
        true_obs,
        position=seen_position,
        velocity=true_obs.velocity + sigma_v * noise[:, 2:],
    )
    obs = Observation(usv.position, usv.velocity, hrov_p, hrov_v, route_dir, seen)
    return obs, true_obs


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "model", "record"))
def rollout(
    config: Config,
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    record: bool = True,
) -> tuple[Trajectory | None, RunMetrics]:
    """Simulate ``n_steps`` planner steps of one scenario.

    Args:
        config: static planner options.
        params: traced parameters.
        scenario: traced scenario (dt, initial state, route, obstacles, …).
        n_steps: static number of steps K (duration/dt).
        model: static USV model, ``"kinematic"`` | ``"first-order"``.
        record: static; return the per-step :class:`Trajectory` (else None).

    Returns:
        (trajectory or None, per-run :class:`RunMetrics`).
    """
    dt = scenario.dt

    def step(carry: Carry, k: jax.Array):
        t = k.astype(dt.dtype) * dt
        obs, true_obs = observe(scenario, carry.usv, t, k)
        out, memory = plan_step(config, params, obs, carry.memory, dt)
        if config.planner == "basic-vo":
            r_tether = tether_radius(config, params, obs, carry.memory.tether_length)
        else:
            r_tether = out.r_disc
        distance_3d = safe_norm(obs.hrov_position - obs.usv_position)
        d_xy = safe_norm(obs.hrov_position[:2] - obs.usv_position[:2])
        m = step_metrics(
            obs.usv_position[:2],
            true_obs,
            r_tether,
            params.hull_radius,
            out.tether_length,
            distance_3d,
            d_xy,
        )
        metrics = carry.metrics.update(m, out.tether_length, out.release, out.mode, dt)
        usv = usv_step(model, carry.usv, out.speed_cmd, out.heading_cmd, scenario)
        rec = None
        if record:
            rec = Trajectory(
                t=t,
                p_usv=obs.usv_position,
                v_usv=obs.usv_velocity,
                p_hrov=obs.hrov_position,
                v_hrov=obs.hrov_velocity,
                route_dir=obs.route_direction,
                p_obs=true_obs.position,
                v_obs=true_obs.velocity,
                p_obs_seen=obs.obstacles.position,
                v_obs_seen=obs.obstacles.velocity,
                psi_obs=true_obs.heading,
                v_nom=out.velocity_nom,
                v_cmd=out.velocity_cmd,
                psi_cmd=out.heading_cmd,
                mode=out.mode,
                release=out.release,
                L_tet=out.tether_length,
                r_disc=out.r_disc,
                r_tether=r_tether,
                d_bd=m.d_bd,
                hull=m.hull,
                m_tet=m.m_tet,
                d_xy=m.d_xy,
                in_risk=out.in_risk,
            )
        return Carry(usv, memory, metrics), rec

    carry, traj = jax.lax.scan(
        step, initial_carry(params, scenario), jnp.arange(n_steps)
    )
    return traj, carry.metrics.finalize()


def obstacle_velocity(speed: jax.Array, heading: jax.Array) -> jax.Array:
    """(…, 2) m/s from speed (…) m/s and heading (…) rad."""
    return jnp.asarray(speed)[..., None] * unit(heading)
