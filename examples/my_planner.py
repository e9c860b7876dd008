"""A 40-line planner of your own: follow the HROV, steer around vessels, pay out tether.

The tutorial in docs/planners.md writes, runs and sweeps this file:

    ttavo simulate builtin:paper --planner examples/my_planner.py:PLANNER
    ttavo sweep examples/my_sweep.toml
"""

import jax.numpy as jnp

from ttavo_jax import Command, ParamSpec, Planner


def init(params, obs):
    return {}  # this planner keeps no state


def step(params, obs, state, dt):
    own = params.planner
    usv, hrov = obs.usv_position[:2], obs.hrov_position[:2]
    # Attraction: track the HROV's position, with its velocity as feed-forward.
    v = obs.hrov_velocity + own["gain"] * (hrov - usv)
    # Repulsion from every active vessel closer than `clearance` (m) plus its length.
    away = usv - obs.obstacles.position[:, :2]
    dist = jnp.sqrt(jnp.sum(away**2, -1) + 1e-9)
    reach = own["clearance"] + obs.obstacles.length
    push = jnp.where(obs.obstacles.active, jnp.maximum(reach - dist, 0.0) / reach, 0.0)
    v = v + own["repulsion"] * jnp.sum(push[:, None] * away / dist[:, None], 0)
    speed = jnp.minimum(jnp.sqrt(jnp.sum(v**2) + 1e-12), params.speed_max)
    heading = jnp.arctan2(v[1], v[0])
    # Tether: pay out while taut (d_UH ≥ 90 % of L), else reel in towards L0.
    d_uh = jnp.sqrt(jnp.sum((obs.usv_position - obs.hrov_position) ** 2))
    length = obs.tether_length
    taut = d_uh >= 0.9 * length
    length = jnp.where(
        taut, length + params.release_rate * dt, length - params.recovery_rate * dt
    )
    length = jnp.clip(length, params.tether_length_nominal, params.tether_length_max)
    return Command(speed, heading, length), state


PLANNER = Planner(
    name="potential-field",
    init=init,
    step=step,
    params=(
        ParamSpec("gain", 0.3, 0.0, 5.0, "1/s", "attraction to the HROV"),
        ParamSpec("clearance", 25.0, 0.0, 200.0, "m", "repulsion range beyond L"),
        ParamSpec("repulsion", 1.5, 0.0, 10.0, "m/s", "repulsion strength"),
    ),
    differentiable=True,
    description="example: potential field around the HROV (examples/my_planner.py)",
)
