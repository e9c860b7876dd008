"""LOS nominal velocity (paper §III-B.1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, unit
from ttavo_jax.core.types import Params


def los_nominal(
    usv_position: ArrayLike,
    hrov_position: ArrayLike,
    route_direction: ArrayLike,
    params: Params,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """LOS nominal tracking velocity.

    ψ_nom = atan2(Δy, Δx) towards the HROV (the route direction when d_xy = 0);
    u_nom = sat_[u_min, u_max](u0 + k_d (d_xy − d_ref)); v_nom = u_nom (cos ψ, sin ψ).

    Returns:
        v_nom (2,) m/s, ψ_nom () rad, u_nom () m/s.
    """
    delta = jnp.asarray(hrov_position)[:2] - jnp.asarray(usv_position)[:2]
    d_xy = safe_norm(delta)
    route = jnp.asarray(route_direction)
    ok = d_xy > 0
    dx = jnp.where(ok, delta[0], route[0])
    dy = jnp.where(ok, delta[1], route[1])
    heading = jnp.arctan2(dy, dx)
    speed = jnp.clip(
        params.cruise_speed + params.distance_gain * (d_xy - params.tracking_distance),
        params.speed_min,
        params.speed_max,
    )
    return speed * unit(heading), heading, speed
