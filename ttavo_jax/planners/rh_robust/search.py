"""rh-robust: rh-search's maneuver search on estimated, route-aware predictions.

The candidate maneuvers, their refinement, the tracking law, the tether schedule and
the selection rule are rh-search's (``planners/rh_search``, docs/rh_search.md). What
differs is what the candidates are scored on (docs/rh_search.md, "rh-robust"):

* obstacles: the estimates of a constant-velocity Kalman filter per obstacle
  (:func:`estimate.kalman_step`), not the raw noisy observation;
* the HROV: along its planned route (:func:`predict.hrov_along_route`), not at
  constant velocity;
* the USV: through its own first-order model with the time constants and yaw-rate
  limit given as planner parameters (:func:`predict.predict_path`), from the modelled
  surge and heading (dead reckoning of its own commands, :func:`estimate.model_step`);
* the current: observed ground velocity minus the modelled water-relative velocity;
* the tether: L ≥ d_UH + slack(t), slack(t) = ``tether_slack`` +
  ``tether_slack_rate``·t (m), the prediction's growing uncertainty.

One scenario per call (:func:`robust_plan`); :func:`robust_batch_planner` maps it over
a batch and skips the candidate search on steps where no scenario re-plans.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.envelope import tether_radius
from ttavo_jax.core.geometry import safe_norm
from ttavo_jax.core.guidance import los_nominal
from ttavo_jax.core.types import MODE_EVASIVE, MODE_NOMINAL, Config, Observation, Params
from ttavo_jax.planners.rh_robust import estimate, predict
from ttavo_jax.planners.rh_search import search as rh
from ttavo_jax.planners.rh_search.search import Maneuvers, RhPlan

# The planner's own parameters (``params.planner``): name → default.
DEFAULTS = {
    "usv_surge_time_s": 0.0,
    "usv_heading_time_s": 0.0,
    "usv_yaw_rate_max": 10.0,
    "obstacle_position_std": 1.0,
    "obstacle_velocity_std": 0.2,
    "obstacle_accel_std": 0.05,
    "tether_slack": 0.3,
    "tether_slack_rate": 0.0,
}


def own(params: Params, name: str) -> jax.Array:
    """A planner parameter by name (its default when ``params.planner`` lacks it)."""
    return jnp.asarray(params.planner.get(name, DEFAULTS[name]))


def lags(params: Params) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(T_u s, T_ψ s, r_max rad/s) of the USV's own model."""
    return tuple(
        own(params, k)
        for k in ("usv_surge_time_s", "usv_heading_time_s", "usv_yaw_rate_max")
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RobustMemory(rh.RhMemory):
    """rh-search's carry (:class:`~ttavo_jax.planners.rh_search.search.RhMemory`,
    whose fields come first) plus the estimators.

    Attributes (beyond RhMemory's):
        surge: () m/s, the modelled water-relative surge speed.
        heading: () rad, the modelled heading.
        track_x: (N, 4) obstacle estimates (x, y, v_x, v_y) [m, m/s].
        track_p: (N, 4, 4) their covariances.
    """

    surge: jax.Array
    heading: jax.Array
    track_x: jax.Array
    track_p: jax.Array

    @classmethod
    def initial(cls, params: Params, obs: Observation) -> RobustMemory:
        """rh-search's initial memory, the USV at rest, the filter at ``obs``."""
        base = rh.RhMemory.initial(params, obs.route_direction)
        z = _measurement(obs)
        r = _noise(params, z.dtype)
        x, p = estimate.kalman_init(z, r)
        fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        return cls(
            **fields,
            surge=jnp.zeros_like(base.tether_length),
            heading=base.heading_cmd,
            track_x=x,
            track_p=p,
        )


def _measurement(obs: Observation) -> jax.Array:
    """(N, 4) observed obstacle (x, y, v_x, v_y)."""
    o = obs.obstacles
    return jnp.concatenate([o.position[:, :2], o.velocity], -1)


def _noise(params: Params, dtype) -> jax.Array:
    return estimate.measurement_noise(
        own(params, "obstacle_position_std"),
        own(params, "obstacle_velocity_std"),
        dtype,
    )


def estimate_state(
    params: Params, obs: Observation, memory: RobustMemory, dt: ArrayLike
) -> RobustMemory:
    """``memory`` after this step's observation: filter update, current estimate."""
    z = _measurement(obs)
    f, q = estimate.cv_matrices(dt, own(params, "obstacle_accel_std"), z.dtype)
    x, p = estimate.kalman_step(
        memory.track_x, memory.track_p, z, f, q, _noise(params, z.dtype)
    )
    current = estimate.current_step(
        memory.current, obs.usv_velocity, memory.surge, memory.heading, dt
    )
    return dataclasses.replace(memory, track_x=x, track_p=p, current=current)


def filtered(obs: Observation, memory: RobustMemory) -> Observation:
    """``obs`` with the obstacles' xy and velocity replaced by the filter's."""
    o = obs.obstacles
    position = jnp.concatenate([memory.track_x[:, :2], o.position[:, 2:]], -1)
    seen = dataclasses.replace(o, position=position, velocity=memory.track_x[:, 2:])
    return dataclasses.replace(obs, obstacles=seen)


def _path(params: Params, obs: Observation, memory: RobustMemory, m: Maneuvers):
    return predict.predict_path(
        lags(params),
        params.rh_tracking_gain,
        params.speed_max,
        params.rh_horizon,
        rh.RH_SAMPLES,
        obs,
        m,
        (memory.surge, memory.heading),
        memory.current,
    )


def _schedule(params, memory, t, d3, dt):
    """(J,) m tether schedule with L ≥ d_UH + slack(t), and slack(t) (J,) m."""
    slack = own(params, "tether_slack") + own(params, "tether_slack_rate") * t
    # rh.tether_plan adds its own TETHER_SLACK; shift the distances by the difference.
    length = rh.tether_plan(
        params, memory.tether_length, d3 + slack - rh.TETHER_SLACK, dt
    )
    return length, slack


def predict_score(params, obs, memory, m, dt):
    """One maneuver (no leading axis) as an ``rh_search.search.PathScore`` on this
    module's predictions; the tether term is 40·min_j(m_tet,j − slack_j/2)."""
    t, usv, hrov = _path(params, obs, memory, m)
    d_xy, d3 = rh.path_distances(obs, usv, hrov)
    length, slack = _schedule(params, memory, t, d3, dt)
    return rh.score_path(memory, t, usv, hrov, d_xy, d3, length, slack)


def choose(config, params, obs, memory, dt):
    """Re-plan: rh-search's candidates, refinement and selection on these scores."""
    return rh.choose(config, params, obs, memory, dt, predict=predict_score)


def act(config, params, obs, memory, dt, best_margin, in_risk):
    """Track ``memory``'s maneuver this step; tether from its predicted schedule;
    advance the USV's own model with the command."""
    usv_xy, hrov_xy = obs.usv_position[:2], obs.hrov_position[:2]
    m = rh.maneuver_of(memory)
    v = predict.desired_velocity(
        params.rh_tracking_gain,
        params.speed_max,
        usv_xy,
        hrov_xy,
        obs.hrov_velocity,
        m,
        0.0,
        memory.current,
    )
    speed = safe_norm(v)
    heading = jnp.where(speed > 1e-6, jnp.arctan2(v[1], v[0]), memory.heading_cmd)
    t, usv, hrov = _path(params, obs, memory, m)
    depth = obs.usv_position[2] - obs.hrov_position[2]
    d3_path = jnp.sqrt(jnp.sum((usv - hrov) ** 2, -1) + depth**2)
    length = _schedule(params, memory, t, d3_path, dt)[0][0]
    v_nom, _, _ = los_nominal(
        obs.usv_position, obs.hrov_position, obs.route_direction, params
    )
    second = memory.switch_in <= 0
    target = jnp.where(second, memory.offset2, memory.offset)
    tracking = (second | (memory.anchored < 0.5)) & jnp.all(target == 0)
    plan = RhPlan(
        velocity_cmd=v,
        heading_cmd=heading,
        speed_cmd=speed,
        tether_length=length,
        distance_3d=safe_norm(obs.hrov_position - obs.usv_position),
        d_xy=safe_norm(hrov_xy - usv_xy),
        r_disc=tether_radius(config, params, obs, memory.tether_length),
        mode=jnp.where(tracking, MODE_NOMINAL, MODE_EVASIVE).astype(jnp.int32),
        release=length > memory.tether_length,
        v_nom=v_nom,
        in_risk=in_risk,
        pre_empty=best_margin <= 0,
        window_overflow=jnp.zeros((), bool),
    )
    surge, psi = estimate.model_step(
        memory.surge, memory.heading, speed, heading, dt, *lags(params)
    )
    nxt = dataclasses.replace(
        memory,
        tether_length=length,
        heading_cmd=heading,
        switch_in=memory.switch_in - dt,
        velocity_cmd=v,
        surge=surge,
        heading=psi,
    )
    return plan, nxt


def robust_plan(config: Config, params: Params, obs, memory, dt):
    """One rh-robust step, one scenario: estimate, re-plan when due, then track."""
    memory = estimate_state(params, obs, memory, dt)
    seen = filtered(obs, memory)
    now = rh.due(params, memory, dt)
    chosen, best, in_risk = choose(config, params, seen, memory, dt)
    memory = jax.tree.map(lambda a, b: jnp.where(now, a, b), chosen, memory)
    memory = dataclasses.replace(
        memory, since_replan=jnp.where(now, dt, memory.since_replan + dt)
    )
    return act(config, params, seen, memory, dt, best, in_risk)


def robust_batch_planner(config: Config, params: Params, dt: jax.Array):
    """``robust_plan`` over a batch (leading B); the search runs only on steps where
    some scenario re-plans (a ``lax.cond`` on the batch)."""

    def plan(obs, memory):
        memory = jax.vmap(estimate_state)(params, obs, memory, dt)
        seen = jax.vmap(filtered)(obs, memory)
        now = jax.vmap(rh.due)(params, memory, dt)
        n = obs.obstacles.active.shape
        dtype = obs.usv_position.dtype

        def search():
            return jax.vmap(functools.partial(choose, config))(params, seen, memory, dt)

        def skip():
            return memory, jnp.full(n[:1], jnp.inf, dtype), jnp.zeros(n, bool)

        chosen, best, in_risk = jax.lax.cond(jnp.any(now), search, skip)
        sel = jax.vmap(
            lambda f, a, b: jax.tree.map(lambda x, y: jnp.where(f, x, y), a, b)
        )
        new = sel(now, chosen, memory)
        since = jnp.where(now, dt, memory.since_replan + dt)
        new = dataclasses.replace(new, since_replan=since)
        best = jnp.where(now, best, jnp.inf)
        in_risk = in_risk & now[:, None]
        return jax.vmap(functools.partial(act, config))(
            params, seen, new, dt, best, in_risk
        )

    return plan
