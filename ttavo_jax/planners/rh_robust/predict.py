"""rh-robust's predictions: the HROV along its planned route, the USV with its lags.

* :func:`hrov_along_route` — the HROV moves along the pair's mission plan
  (``obs.route``, ``obs.route_count``) at its observed speed from its observed
  position, and stops at the last waypoint (what ``core.vehicles.hrov_at`` does; here
  from the observation alone: the arc position is the projection onto the route).
* :func:`predict_path` — the USV under the tracking law of rh-search
  (``rh_search.search.track_velocity``), through its own first-order surge / heading
  model (:func:`estimate.model_step`) in ``SUBSTEPS`` sub-steps per coarse sample,
  plus the estimated current.

One scenario, one maneuver per call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, unit
from ttavo_jax.core.types import Observation
from ttavo_jax.planners.rh_robust.estimate import model_step

SUBSTEPS = 3  # model sub-steps per coarse sample (h/3 = 0.5 s at the 90 s horizon)


def _route(obs: Observation):
    """Segment starts (R−1, 2), unit directions (R−1, 2), lengths (R−1,), arc (R−1,)."""
    route = obs.route
    seg = route[1:] - route[:-1]
    lengths = safe_norm(seg)
    real = jnp.arange(seg.shape[0]) < obs.route_count - 1
    lengths = jnp.where(real & (lengths > 0), lengths, 0.0)
    ok = lengths > 0
    dirs = jnp.where(ok[:, None], seg / jnp.where(ok, lengths, 1.0)[:, None], 0.0)
    starts = jnp.concatenate([jnp.zeros(1, lengths.dtype), jnp.cumsum(lengths)[:-1]])
    return route[:-1], dirs, lengths, starts


def _arc_position(obs: Observation, route) -> jax.Array:
    """() m, arc length of the route point nearest the observed HROV."""
    origin, dirs, lengths, starts = route
    p = obs.hrov_position[:2]
    along = jnp.clip(jnp.sum((p - origin) * dirs, -1), 0.0, lengths)
    foot = origin + along[:, None] * dirs
    dist = jnp.where(lengths > 0, safe_norm(foot - p), jnp.inf)
    i = jnp.argmin(dist)
    return starts[i] + along[i]


def _point_at(route, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Route point (…, 2) m and segment direction (…, 2) at arc length s (…) m."""
    origin, dirs, lengths, starts = route
    valid = (lengths > 0) & (starts <= s[..., None])  # (…, R−1)
    n = lengths.shape[0]
    idx = jnp.where(jnp.any(valid, -1), n - 1 - jnp.argmax(valid[..., ::-1], -1), 0)
    direction = dirs[idx]
    return origin[idx] + (s - starts[idx])[..., None] * direction, direction


def hrov_along_route(obs: Observation, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Predicted HROV xy (…, 2) m and velocity (…, 2) m/s at times t (…) s from now.

    Along the planned route at the observed speed |v_HROV|, stopping at its end; the
    observed offset from the route (zero for a vehicle on it) is kept. A route without
    a segment: constant velocity.
    """
    route = _route(obs)
    _, _, lengths, _ = route
    total = jnp.sum(lengths)
    speed = safe_norm(obs.hrov_velocity)
    s0 = _arc_position(obs, route)
    here, _ = _point_at(route, s0)
    s = jnp.minimum(s0 + speed * t, total)
    xy, direction = _point_at(route, s)
    xy = xy + (obs.hrov_position[:2] - here)
    moving = (s0 + speed * t) < total
    velocity = jnp.where(moving[..., None], speed[..., None] * direction, 0.0)
    has_route = total > 0
    cv = obs.hrov_position[:2] + t[..., None] * obs.hrov_velocity
    cv_v = jnp.broadcast_to(obs.hrov_velocity, cv.shape)
    return jnp.where(has_route, xy, cv), jnp.where(has_route, velocity, cv_v)


def desired_velocity(
    tracking_gain, speed_max, position, hrov_xy, hrov_v, m, elapsed, current
) -> jax.Array:
    """(2,) m/s water-relative command of rh-search's tracking law (one maneuver ``m``).

    v_feed + k·(target − p) − current, clipped to ``speed_max``; the target is the
    anchor before the switch of a "wait" maneuver, else HROV + offset (the second
    offset from ``m.switch`` s on).
    """
    second = elapsed >= m.switch
    wait = (m.anchored > 0.5) & ~second
    target = jnp.where(wait, m.anchor, hrov_xy + jnp.where(second, m.offset2, m.offset))
    feed = jnp.where(wait, 0.0, 1.0) * hrov_v
    desired = feed + tracking_gain * (target - position) - current
    speed = safe_norm(desired)
    return desired * jnp.minimum(1.0, speed_max / jnp.maximum(speed, 1e-9))


def predict_path(
    lags: tuple,
    tracking_gain: ArrayLike,
    speed_max: ArrayLike,
    horizon_s: ArrayLike,
    samples: int,
    obs: Observation,
    m,
    state0: tuple[jax.Array, jax.Array],
    current: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Predicted USV and HROV positions of one maneuver at the coarse samples.

    Args:
        lags: (T_u s, T_ψ s, r_max rad/s) of the USV's own model.
        state0: the modelled (surge () m/s, heading () rad) now.
        current: (2,) m/s, the estimated current.
        samples: static J; samples are ``horizon_s / (J − 1)`` apart, 0 is now.

    Returns:
        t (J,) s, USV xy (J, 2) m, HROV xy (J, 2) m.
    """
    dtype = obs.usv_position.dtype
    h = horizon_s / (samples - 1)
    hs = h / SUBSTEPS
    t = h * jnp.arange(samples, dtype=dtype)
    fine = hs * jnp.arange((samples - 1) * SUBSTEPS, dtype=dtype)
    hrov_f, hrov_vf = hrov_along_route(obs, fine)
    hrov_t, _ = hrov_along_route(obs, t)

    def sub(carry, inputs):
        p, u, psi = carry
        hp, hv, tj = inputs
        v = desired_velocity(tracking_gain, speed_max, p, hp, hv, m, tj, current)
        speed = safe_norm(v)
        heading_cmd = jnp.where(speed > 1e-6, jnp.arctan2(v[1], v[0]), psi)
        u, psi = model_step(u, psi, speed, heading_cmd, hs, *lags)
        p = p + hs * (u * unit(psi) + current)
        return (p, u, psi), p

    carry = (obs.usv_position[:2], state0[0], state0[1])
    _, usv = jax.lax.scan(sub, carry, (hrov_f, hrov_vf, fine))
    usv = usv[SUBSTEPS - 1 :: SUBSTEPS]
    usv = jnp.concatenate([obs.usv_position[None, :2], usv])
    return t, usv, hrov_t
