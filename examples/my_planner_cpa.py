"""A variant of my_planner.py that anticipates: the repulsion acts on each vessel's
predicted closest approach within ``lookahead`` seconds, not on where it is now.

Its four weights decide whether it avoids at all, which makes it the tuner's example
(``ttavo tune examples/tune_my_planner.toml``, docs/results/tuning.md).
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
    # Each vessel's closest approach within the lookahead (constant velocities).
    rel_p = obs.obstacles.position[:, :2] - usv
    rel_v = obs.obstacles.velocity - obs.usv_velocity
    closing = -jnp.sum(rel_p * rel_v, -1) / (jnp.sum(rel_v**2, -1) + 1e-9)
    t_cpa = jnp.clip(closing, 0.0, own["lookahead"])
    away = -(rel_p + rel_v * t_cpa[:, None])  # from the vessel there to the USV there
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
    name="potential-field-cpa",
    init=init,
    step=step,
    params=(
        ParamSpec("gain", 0.3, 0.0, 5.0, "1/s", "attraction to the HROV"),
        ParamSpec("clearance", 25.0, 0.0, 200.0, "m", "repulsion range beyond L"),
        ParamSpec("repulsion", 1.5, 0.0, 10.0, "m/s", "repulsion strength"),
        ParamSpec("lookahead", 2.0, 0.0, 60.0, "s", "closest-approach horizon"),
    ),
    differentiable=True,
    description="example: potential field on predicted closest approaches "
    "(examples/my_planner_cpa.py)",
)
