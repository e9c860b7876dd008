"""Vehicle motion over one Δt: USV models, HROV route following, obstacles.

docs/method.md §5.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core import autopilot
from ttavo_jax.core.geometry import safe_norm, unit, wrap
from ttavo_jax.core.types import Obstacles, Scenario
from ttavo_jax.core.usv3dof import Dof3State, rk4


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class UsvState:
    """USV state.

    Attributes:
        position: (3,) m.
        velocity: (2,) m/s, horizontal ground velocity.
        heading: () rad (first-order model; the kinematic model tracks ψ_cmd).
        surge: () m/s, water-relative surge speed (first-order and 3-DOF models).
        dof3: the ``3dof`` model's body velocities, propeller and autopilot states
            (:class:`~ttavo_jax.core.usv3dof.Dof3State`); zeros, and left as they are,
            for the other models.
    """

    position: jax.Array
    velocity: jax.Array
    heading: jax.Array
    surge: jax.Array
    dof3: Dof3State


# Integration sub-steps of the 3-DOF model per Δt (RK4 each, the autopilot sampled at
# each): h = Δt/2 = 0.05 s at the default Δt (docs/method.md §5 "The 3-DOF model").
DOF3_SUBSTEPS = 2


def usv_at_rest(position: jax.Array, heading: jax.Array) -> UsvState:
    """USV at rest at ``position`` (3,) m heading ``heading`` () rad (every model)."""
    dtype = position.dtype
    z = jnp.zeros((), dtype)
    return UsvState(position, jnp.zeros(2, dtype), heading, z, Dof3State.zeros(dtype))


def _dof3_step(state: UsvState, speed_cmd, heading_cmd, scenario: Scenario) -> UsvState:
    """Advance the 3-DOF model + autopilot by Δt in DOF3_SUBSTEPS RK4 sub-steps."""
    d = state.dof3
    h = scenario.dt / DOF3_SUBSTEPS
    dtype = state.position.dtype
    speed_cmd = jnp.asarray(speed_cmd, dtype)
    heading_cmd = jnp.asarray(heading_cmd, dtype)
    y = jnp.concatenate([state.position[:2], state.heading[None], d.nu, d.shaft])
    psi_d, r_d = state.heading + d.heading_offset, d.yaw_rate_ref
    s_int, h_int, u_d = d.speed_integral, d.heading_integral, d.speed_ref
    for _ in range(DOF3_SUBSTEPS):
        ref, psi_d, r_d = autopilot.reference_step(
            psi_d, r_d, heading_cmd, scenario.yaw_rate_max, h
        )
        speed_ref, u_d = autopilot.speed_reference_step(u_d, speed_cmd, h)
        cmd = autopilot.control(y[3:6], y[2], ref, speed_ref, s_int, h_int, h)
        s_int, h_int = cmd.speed_integral, cmd.heading_integral
        y = rk4(y, cmd.shaft, scenario.current, h)
    heading = wrap(y[2])
    nu = y[3:6]
    c, s = jnp.cos(heading), jnp.sin(heading)
    velocity = (
        jnp.stack([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1]]) + scenario.current
    )
    position = jnp.concatenate([y[:2], state.position[2:]])
    offset = wrap(psi_d - heading)
    dof3 = Dof3State(nu, y[6:8], s_int, h_int, offset, r_d, u_d)
    return UsvState(position, velocity, heading, nu[0], dof3)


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
    ``3dof``: the Otter-class maneuvering model under its autopilot
    (:func:`_dof3_step`, docs/method.md §5).
    """
    dt = scenario.dt
    if model == "3dof":
        return _dof3_step(state, speed_cmd, heading_cmd, scenario)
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
    return UsvState(position, velocity, heading, surge, state.dof3)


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
