"""One closed-loop step, written once for the hard and the soft planner.

Step k (t_k = kΔt, docs/method.md §5): the planner sees the state at t_k (obstacles
with their noise), decides, the step's safety metrics are measured on the TRUE state
(docs/method.md §6), and the USV moves by Δt (the HROV and the obstacles are functions
of t). :func:`closed_loop_step` is that skeleton with the planner passed in:

* ``sim.rollout`` passes the hard planner over a batch of B scenarios
  (``batched=True``), so that it can compact the scenarios that need the candidate
  grid (``planner.prelude`` / ``evade`` / ``finish``);
* ``core.soft_rollout`` passes ``soft.soft_plan_step`` for one scenario.

The skeleton lives in core/ rather than sim/ because it is pure per-scenario JAX like
the other kernels and the differentiable rollout (a kernel used by tuning) needs it:
core never imports sim.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.core.metrics import StepMetrics, step_metrics
from ttavo_jax.core.planner import tether_radius
from ttavo_jax.core.types import (
    Config,
    Observation,
    Obstacles,
    Params,
    PlannerMemory,
    Scenario,
)
from ttavo_jax.core.vehicles import (
    UsvState,
    first_route_direction,
    hrov_at,
    obstacles_at,
    usv_at_rest,
    usv_step,
)

# plan_fn(obs, memory) -> (plan, next memory). ``plan`` has the attributes speed_cmd,
# heading_cmd, tether_length (L_tet^t), distance_3d, d_xy and r_disc, each with the
# leading batch axis when the step is batched.
PlanFn = Callable[[Observation, PlannerMemory], tuple[Any, PlannerMemory]]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LoopStep:
    """What one closed-loop step saw, decided and measured (leading B if batched).

    Attributes:
        t: () s, t_k.
        obs: the planner's observation at t_k (obstacles with noise).
        true_obs: the true obstacles at t_k.
        plan: the planner's output (see :data:`PlanFn`).
        memory: the planner memory for step k + 1.
        r_tether: (N,) m, the tether-aware radius of the metrics.
        metrics: the step's :class:`StepMetrics` (true state).
        usv: the USV state at t_{k+1}.
    """

    t: jax.Array
    obs: Observation
    true_obs: Obstacles
    plan: Any
    memory: PlannerMemory
    r_tether: jax.Array
    metrics: StepMetrics
    usv: UsvState


def initial_state(params: Params, scenario: Scenario) -> tuple[UsvState, PlannerMemory]:
    """USV at rest heading along the route; planner memory per docs/method.md §4."""
    route_dir = first_route_direction(scenario)
    heading = jnp.arctan2(route_dir[1], route_dir[0])
    usv = usv_at_rest(scenario.usv_position, heading)
    return usv, PlannerMemory.initial(params, route_dir)


def observe(
    scenario: Scenario, usv: UsvState, t: jax.Array, k: jax.Array
) -> tuple[Observation, Obstacles]:
    """The planner's observation at t (obstacle noise of step k), the true obstacles.

    The noise is N(0, σ_p²) on the obstacles' x, y and N(0, σ_v²) on their velocity,
    drawn from ``scenario.noise_key`` folded with k (the same draw whatever the batch).
    """
    hrov_p, hrov_v, route_dir = hrov_at(scenario, t)
    true_obs = obstacles_at(scenario.obstacles, t)
    key = jax.random.fold_in(jax.random.wrap_key_data(scenario.noise_key), k)
    shape = true_obs.position.shape[:-1] + (4,)
    noise = jax.random.normal(key, shape, usv.position.dtype)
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


def closed_loop_step(
    plan_fn: PlanFn,
    config: Config,
    params: Params,
    scenario: Scenario,
    usv: UsvState,
    memory: PlannerMemory,
    k: jax.Array,
    model: str,
    batched: bool = False,
) -> LoopStep:
    """Observe → plan → metrics → vehicle step at step k (module docstring).

    Args:
        plan_fn: the planner, ``plan_fn(obs, memory) -> (plan, next memory)``.
        config: static options (the variant picks the metrics' radius).
        params, scenario, usv, memory: per scenario, or with a leading batch axis B on
            every leaf when ``batched``.
        k: () int32 step index (shared by the batch).
        model: static USV model (``vehicles.usv_step``).
        batched: static; map the per-scenario parts over B while ``plan_fn`` sees the
            whole batch (the hard engine compacts over it).

    Returns:
        :class:`LoopStep`.
    """

    def each(fn, in_axes=0):
        return jax.vmap(fn, in_axes=in_axes) if batched else fn

    dt = scenario.dt
    t = k.astype(dt.dtype) * dt
    obs, true_obs = each(observe, (0, 0, 0, None))(scenario, usv, t, k)
    plan, next_memory = plan_fn(obs, memory)
    # The metrics use the tether-aware radius for every variant (docs/method.md §6).
    if config.planner == "basic-vo":
        radius = functools.partial(tether_radius, config)
        r_tether = each(radius)(params, obs, memory.tether_length)
    else:
        r_tether = plan.r_disc
    m = each(step_metrics)(
        obs.usv_position[..., :2],
        true_obs,
        r_tether,
        params.hull_radius,
        plan.tether_length,
        plan.distance_3d,
        plan.d_xy,
    )
    move = functools.partial(usv_step, model)
    next_usv = each(move)(usv, plan.speed_cmd, plan.heading_cmd, scenario)
    return LoopStep(t, obs, true_obs, plan, next_memory, r_tether, m, next_usv)
