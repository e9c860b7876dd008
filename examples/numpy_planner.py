"""examples/my_planner.py's potential field in NumPy, through the host adapter.

The same planner and parameters, written for NumPy arrays with a leading batch axis B
(docs/planners.md, "Planners that are not JAX"): ``host_planner`` runs it behind
``jax.pure_callback``, once per step for the whole batch.

    ttavo simulate builtin:paper --planner examples/numpy_planner.py:PLANNER
"""

import numpy as np

from ttavo_jax import ParamSpec, host_planner


def step(params, obs, state, dt):
    # params: dict of (B,) arrays; obs: an Observation of NumPy arrays (B, …).
    usv, hrov = obs.usv_position[:, :2], obs.hrov_position[:, :2]
    v = obs.hrov_velocity + params["gain"][:, None] * (hrov - usv)
    away = usv[:, None, :] - obs.obstacles.position[:, :, :2]  # (B, N, 2)
    dist = np.sqrt(np.sum(away**2, -1) + 1e-9)
    reach = params["clearance"][:, None] + obs.obstacles.length
    push = np.where(obs.obstacles.active, np.maximum(reach - dist, 0.0) / reach, 0.0)
    v = v + params["repulsion"][:, None] * np.sum(
        push[..., None] * away / dist[..., None], 1
    )
    speed = np.minimum(np.sqrt(np.sum(v**2, -1) + 1e-12), params["speed_max"])
    heading = np.arctan2(v[:, 1], v[:, 0])
    d_uh = np.sqrt(np.sum((obs.usv_position - obs.hrov_position) ** 2, -1))
    length = obs.tether_length
    taut = d_uh >= 0.9 * length
    length = np.where(
        taut,
        length + params["release_rate"] * dt,
        length - params["recovery_rate"] * dt,
    )
    length = np.clip(
        length, params["tether_length_nominal"], params["tether_length_max"]
    )
    return speed, heading, length, state


PLANNER = host_planner(
    "potential-field-numpy",
    step,
    params=(
        ParamSpec("gain", 0.3, 0.0, 5.0, "1/s", "attraction to the HROV"),
        ParamSpec("clearance", 25.0, 0.0, 200.0, "m", "repulsion range beyond L"),
        ParamSpec("repulsion", 1.5, 0.0, 10.0, "m/s", "repulsion strength"),
    ),
    description="example: the potential field in NumPy (examples/numpy_planner.py)",
)
