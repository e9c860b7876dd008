"""Tether length management and the release velocity constraint (paper §III-A).

eq. tether_update (release / recovery), eq. tether_velocity (V_tet), docs/method.md §3,
steps 4-5.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, safe_sqrt
from ttavo_jax.core.types import Params


def released_length(
    tether_length: ArrayLike, params: Params, dt: ArrayLike
) -> jax.Array:
    """() m, min(L_max, L_prev + L̇_rel·Δt): the released L and L_ava^t."""
    return jnp.minimum(
        params.tether_length_max, tether_length + params.release_rate * dt
    )


def recovered_length(
    tether_length: ArrayLike,
    params: Params,
    dt: ArrayLike,
    distance_3d: ArrayLike,
    guard: bool = False,
) -> jax.Array:
    """() m, max(L0, L_prev − L̇_rec·Δt) (eq. tether_update, R_rec branch).

    With ``guard`` (``recovery_guard`` extension) recovery never takes L below
    d_UH/η_rel (nor raises it above L_prev).
    """
    length = jnp.maximum(
        params.tether_length_nominal, tether_length - params.recovery_rate * dt
    )
    if guard:
        floor = jnp.minimum(tether_length, distance_3d / params.release_threshold)
        length = jnp.maximum(length, floor)
    return length


def update_length(
    tether_length: ArrayLike,
    params: Params,
    dt: ArrayLike,
    nominal_safe: ArrayLike,
    distance_3d: ArrayLike,
    enabled: bool = True,
    guard: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """eq. tether_update: the new L_tet^t and the rule that fired.

    Args:
        tether_length: () m, L_prev = L_tet^{t−Δt}.
        nominal_safe: () bool, v_nom ∉ V_forb.
        distance_3d: () m, d_UH^t.
        enabled: static; False for planar-vo / basic-vo (L stays as it is).
        guard: static ``recovery_guard``.

    Returns:
        (L_tet^t () m, release () bool [R_rel], recover () bool [R_rec]).
    """
    tether_length = jnp.asarray(tether_length)
    release = ~nominal_safe & (distance_3d >= params.release_threshold * tether_length)
    recover = nominal_safe & (tether_length > params.tether_length_nominal)
    if not enabled:
        false = jnp.zeros((), bool)
        return tether_length, false, false
    new = jnp.where(
        release,
        released_length(tether_length, params, dt),
        jnp.where(
            recover,
            recovered_length(tether_length, params, dt, distance_3d, guard),
            tether_length,
        ),
    )
    return new, release, recover


def separation(
    usv_position: ArrayLike, hrov_position: ArrayLike, previous_dir: ArrayLike
) -> tuple[jax.Array, jax.Array]:
    """e_UH^t (2,) from the HROV to the USV, and d_UH,xy () m.

    The previous valid direction is used when d_UH,xy = 0 (docs/method.md §3, step 5).
    """
    delta = jnp.asarray(usv_position)[:2] - jnp.asarray(hrov_position)[:2]
    d_xy = safe_norm(delta)
    ok = d_xy > 0
    e = jnp.where(ok, delta / jnp.where(ok, d_xy, 1.0), jnp.asarray(previous_dir))
    return e, d_xy


def separation_rate_limit(
    available_length: ArrayLike, height: ArrayLike, d_xy: ArrayLike, dt: ArrayLike
) -> jax.Array:
    """() m/s, c_xy = (√max(L_ava² − h², 0) − d_UH,xy)/Δt (eq. tether_velocity)."""
    reach = jnp.maximum(
        jnp.asarray(available_length) ** 2 - jnp.asarray(height) ** 2, 0.0
    )
    reach = safe_sqrt(reach)
    return (reach - d_xy) / dt


def tether_excess(
    velocities: ArrayLike,
    separation_dir: ArrayLike,
    hrov_velocity: ArrayLike,
    c_xy: ArrayLike,
) -> jax.Array:
    """(…) m/s, e_UHᵀ(v − v_HROV,xy) − c_xy; v ∈ V_tet iff ≤ 0 (eq. tether_velocity)."""
    rel = jnp.asarray(velocities) - jnp.asarray(hrov_velocity)
    return jnp.sum(rel * jnp.asarray(separation_dir), axis=-1) - c_xy
