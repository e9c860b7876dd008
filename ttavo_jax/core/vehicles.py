"""Vehicle motion over one Δt: USV models, HROV route following, obstacles.

docs/method.md §5.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm, unit, wrap
from ttavo_jax.core.types import Obstacles, Scenario


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class UsvState:
    """USV state.

    Attributes:
        position: (3,) m.
        velocity: (2,) m/s, horizontal ground velocity.
        heading: () rad (first-order model; the kinematic model tracks ψ_cmd).
        surge: () m/s, water-relative surge speed (first-order model).
    """

    position: jax.Array
    velocity: jax.Array
    heading: jax.Array
    surge: jax.Array


def usv_step(
    model: str,
    state: UsvState,
    speed_cmd: ArrayLike,
    heading_cmd: ArrayLike,
    scenario: Scenario,
) -> UsvState:
    """Advance the USV by Δt.

    ``kinematic``: the velocity equals the command (plus the current).
    ``first-order``: u̇ = (u_cmd − u)/T_u; ψ̇ = sat_{±r_max}(wrap(ψ_cmd − ψ)/T_ψ);
    velocity u·(cos ψ, sin ψ) + current. Both integrate with explicit Euler, the
    position with the velocity after the update.
    """
    dt = scenario.dt
    if model == "kinematic":
        surge = jnp.asarray(speed_cmd, state.surge.dtype)
        heading = jnp.asarray(heading_cmd, state.heading.dtype)
    elif model == "first-order":
        surge = (
            state.surge + dt * (speed_cmd - state.surge) / scenario.surge_time_constant
        )
        rate = wrap(heading_cmd - state.heading) / scenario.heading_time_constant
        rate = jnp.clip(rate, -scenario.yaw_rate_max, scenario.yaw_rate_max)
        heading = wrap(state.heading + dt * rate)
    else:
        raise ValueError(f"unknown USV model {model!r}")
    velocity = surge * unit(heading) + scenario.current
    position = state.position + dt * jnp.concatenate(
        [velocity, jnp.zeros(1, velocity.dtype)]
    )
    return UsvState(position, velocity, heading, surge)


def route_geometry(scenario: Scenario) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Cumulative arc length (R,), segment unit directions (R−1, 2), total length ()."""
    route = scenario.route
    seg = route[1:] - route[:-1]
    lengths = safe_norm(seg)
    real = jnp.arange(seg.shape[0]) < scenario.route_count - 1
    lengths = jnp.where(real, lengths, 0.0)
    ok = lengths > 0
    dirs = jnp.where(ok[:, None], seg / jnp.where(ok, lengths, 1.0)[:, None], 0.0)
    cum = jnp.concatenate([jnp.zeros(1, lengths.dtype), jnp.cumsum(lengths)])
    return cum, dirs, cum[-1]


def first_route_direction(scenario: Scenario) -> jax.Array:
    """(2,) unit direction of the first non-degenerate route segment (+x if none)."""
    _, dirs, _ = route_geometry(scenario)
    ok = safe_norm(dirs) > 0
    first = jnp.argmax(ok)
    return jnp.where(jnp.any(ok), dirs[first], jnp.array([1.0, 0.0], dirs.dtype))


def hrov_at(scenario: Scenario, t: ArrayLike) -> tuple[jax.Array, jax.Array, jax.Array]:
    """HROV position (3,), horizontal velocity (2,) and route direction (2,) at time t.

    The HROV starts at the first waypoint (its own x, y are replaced by it) and moves
    along the polyline at ``hrov_speed``; after the last waypoint it stops. The route
    direction is that of the current segment (of the last one once stopped).
    """
    cum, dirs, total = route_geometry(scenario)
    s = jnp.clip(scenario.hrov_speed * t, 0.0, total)
    n_seg = dirs.shape[0]
    # Current segment: the last real one whose start is ≤ s (zero-length ones skipped).
    starts = cum[:-1]
    valid = (safe_norm(dirs) > 0) & (starts <= s)
    idx = jnp.where(jnp.any(valid), n_seg - 1 - jnp.argmax(valid[::-1]), 0)
    direction = jnp.where(jnp.any(valid), dirs[idx], first_route_direction(scenario))
    xy = scenario.route[idx] + (s - starts[idx]) * direction
    xy = jnp.where(jnp.any(valid), xy, scenario.route[0])
    moving = (s < total) & (scenario.hrov_speed > 0)
    velocity = jnp.where(moving, scenario.hrov_speed, 0.0) * direction
    position = jnp.concatenate([xy, scenario.hrov_position[2:3]])
    return position, velocity, direction


def obstacles_at(obstacles: Obstacles, t: ArrayLike) -> Obstacles:
    """Constant-velocity obstacles at time t (positions at the waterline)."""
    shift = jnp.asarray(t) * obstacles.velocity
    zeros = jnp.zeros(shift.shape[:-1] + (1,), shift.dtype)
    position = obstacles.position + jnp.concatenate([shift, zeros], axis=-1)
    return dataclasses.replace(obstacles, position=position)
