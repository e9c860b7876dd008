"""One closed-loop step, written once for every planner (docs/planners.md).

Step k (t_k = kΔt, docs/method.md §5): the planner sees the state at t_k (obstacles
with their noise) and returns a :class:`~ttavo_jax.core.types.Command`; the simulator
checks and enforces it (:func:`enforce`), measures the step's safety metrics on the
TRUE state with its own tether length (docs/method.md §6), and moves the USV by Δt
(the HROV and the obstacles are functions of t). Nothing the planner returns enters
the metrics except the enforced command (docs/planners.md, "What the simulator
enforces").

:func:`closed_loop_step` is that skeleton with the planner passed in as
``plan_fn(obs, state) -> (Command, state)``:

* ``sim.rollout`` passes a planner over a batch of B scenarios (``batched=True``), so
  that a planner's batched step can compact over it (TTA-VO's engine does);
* ``core.soft_rollout`` passes a differentiable planner for one scenario.

The skeleton lives in core/ because the differentiable rollout (a kernel used by
tuning) needs it too: core never imports sim or planners.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.core.envelope import tether_radius
from ttavo_jax.core.geometry import safe_norm, unit, wrap
from ttavo_jax.core.metrics import StepMetrics, step_metrics
from ttavo_jax.core.types import (
    Command,
    Config,
    Observation,
    Obstacles,
    Params,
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

# Relative slack on u_max before a speed counts as a violation and is clipped: the
# norm of a command built at u_max can exceed it by a few ulps. The proof of
# unavoidability uses the same bound (avoid/proof.py: speed_bound).
SPEED_TOLERANCE = 1e-5

# plan_fn(obs, state) -> (Command, next state); leading batch axis when batched.
PlanFn = Callable[[Observation, Any], tuple[Command, Any]]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Enforced:
    """A command after the simulator's checks (docs/planners.md).

    Attributes:
        speed: () m/s, in [0, u_max·(1 + SPEED_TOLERANCE)] (u_max when the command
            exceeded that).
        heading: () rad, wrapped to (−π, π].
        tether_length: () m, L_tet^k within the tether limits and rates.
        finite: () bool, the planner's command was finite (else: stop, hold heading
            and tether, and the run is marked invalid).
        violation: () bool, the command broke a speed or tether limit (clipped).
    """

    speed: jax.Array
    heading: jax.Array
    tether_length: jax.Array
    finite: jax.Array
    violation: jax.Array


def tether_limits(
    params: Params, tether_prev: jax.Array, dt: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """() m, the lowest and highest L_tet^k reachable from L_tet^{k−1} in one Δt.

    [max(L0, L_prev − L̇_rec·Δt), min(L_max, L_prev + L̇_rel·Δt)]: the winch's rates
    and the tether's length limits (docs/planners.md). Written as the built-in release
    and recovery rules write them, so their lengths pass unchanged.
    """
    low = jnp.maximum(
        params.tether_length_nominal, tether_prev - params.recovery_rate * dt
    )
    high = jnp.minimum(params.tether_length_max, tether_prev + params.release_rate * dt)
    return low, jnp.maximum(high, low)


def enforce(
    params: Params,
    command: Command,
    heading_now: jax.Array,
    tether_prev: jax.Array,
    dt: jax.Array,
) -> Enforced:
    """Check one scenario's command and bring it within the limits.

    A non-finite speed, heading or length makes the whole command a stop that holds
    the heading ``heading_now`` (rad) and the tether ``tether_prev`` (m). A speed
    outside [0, u_max] or a length outside :func:`tether_limits` is clipped and
    flagged. Commands within the limits pass bit for bit.
    """
    speed = jnp.asarray(command.speed, tether_prev.dtype)
    heading = jnp.asarray(command.heading, tether_prev.dtype)
    length = jnp.asarray(command.tether_length, tether_prev.dtype)
    finite = jnp.isfinite(speed) & jnp.isfinite(heading) & jnp.isfinite(length)
    speed = jnp.where(finite, speed, 0.0)
    heading = jnp.where(finite, heading, heading_now)
    length = jnp.where(finite, length, tether_prev)
    u_top = params.speed_max * (1.0 + SPEED_TOLERANCE)
    low, high = tether_limits(params, tether_prev, dt)
    bad_speed = (speed < 0.0) | (speed > u_top)
    bad_length = (length < low) | (length > high)
    # Round-off above u_max passes (bounded by u_top); a real violation gets u_max.
    speed = jnp.where(speed > u_top, params.speed_max, jnp.maximum(speed, 0.0))
    length = jnp.clip(length, low, high)
    heading = jnp.where(jnp.abs(heading) <= jnp.pi, heading, wrap(heading))
    return Enforced(speed, heading, length, finite, bad_speed | bad_length)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LoopStep:
    """What one closed-loop step saw, decided and measured (leading B if batched).

    Attributes:
        t: () s, t_k.
        obs: the planner's observation at t_k (obstacles with noise).
        true_obs: the true obstacles at t_k.
        command: the planner's :class:`Command`, as returned.
        enforced: the command the USV executed (:class:`Enforced`).
        velocity_cmd: (2,) m/s, the executed water-relative velocity command.
        state: the planner state for step k + 1.
        r_tether: (N,) m, the tether-aware radius of the metrics (≥ r_safe).
        metrics: the step's :class:`StepMetrics` (true state).
        usv: the USV state at t_{k+1}.
    """

    t: jax.Array
    obs: Observation
    true_obs: Obstacles
    command: Command
    enforced: Enforced
    velocity_cmd: jax.Array
    state: Any
    r_tether: jax.Array
    metrics: StepMetrics
    usv: UsvState

    @property
    def tether_length(self) -> jax.Array:
        """() m, the tether length after the step, L_tet^k."""
        return self.enforced.tether_length


def initial_usv(scenario: Scenario) -> UsvState:
    """USV at rest, heading along the route's first segment (docs/method.md §5)."""
    route_dir = first_route_direction(scenario)
    heading = jnp.arctan2(route_dir[1], route_dir[0])
    return usv_at_rest(scenario.usv_position, heading)


def observe(
    scenario: Scenario,
    usv: UsvState,
    t: jax.Array,
    k: jax.Array,
    tether_length: jax.Array | None = None,
) -> tuple[Observation, Obstacles]:
    """The planner's observation at t (obstacle noise of step k), the true obstacles.

    The noise is N(0, σ_p²) on the obstacles' x, y and N(0, σ_v²) on their velocity,
    drawn from ``scenario.noise_key`` folded with k (the same draw whatever the batch).
    ``tether_length`` (m) is the winch's length L_tet^{k−1}; the HROV's planned route
    is the pair's own mission plan (docs/planners.md, "The observation").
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
    obs = Observation(
        usv.position,
        usv.velocity,
        hrov_p,
        hrov_v,
        route_dir,
        seen,
        tether_length=tether_length,
        route=scenario.route,
        route_count=scenario.route_count,
    )
    return obs, true_obs


def truth(obs: Observation, true_obs: Obstacles) -> Observation:
    """The observation with the true obstacles (what the metrics are measured on)."""
    return dataclasses.replace(obs, obstacles=true_obs)


def measure(
    config: Config,
    params: Params,
    obs: Observation,
    true_obs: Obstacles,
    tether_prev: jax.Array,
    tether_length: jax.Array,
) -> tuple[jax.Array, StepMetrics]:
    """(r_tether (N,) m, :class:`StepMetrics`) of one scenario from the true state.

    The radius is the tether-aware one from the state at k and L_tet^{k−1} for every
    planner; d_UH and d_UH,xy are the true USV–HROV distances (docs/method.md §6).
    """
    seen_true = truth(obs, true_obs)
    r_tether = tether_radius(config, params, seen_true, tether_prev)
    d_xy = safe_norm(obs.usv_position[:2] - obs.hrov_position[:2])
    distance_3d = safe_norm(obs.hrov_position - obs.usv_position)
    m = step_metrics(
        obs.usv_position[:2],
        true_obs,
        r_tether,
        params.hull_radius,
        tether_length,
        distance_3d,
        d_xy,
    )
    return r_tether, m


def closed_loop_step(
    plan_fn: PlanFn,
    config: Config,
    params: Params,
    scenario: Scenario,
    usv: UsvState,
    tether_prev: jax.Array,
    state: Any,
    k: jax.Array,
    model: str,
    batched: bool = False,
) -> LoopStep:
    """Observe → plan → enforce → metrics → vehicle step at step k (module docstring).

    Args:
        plan_fn: the planner, ``plan_fn(obs, state) -> (Command, next state)``.
        config: static options (the metrics' envelope discretisation).
        params, scenario, usv, state: per scenario, or with a leading batch axis B on
            every leaf when ``batched``.
        tether_prev: () m, the tether length L_tet^{k−1} (B,) when batched.
        k: () int32 step index (shared by the batch).
        model: static USV model (``vehicles.usv_step``).
        batched: static; map the per-scenario parts over B while ``plan_fn`` sees the
            whole batch.

    Returns:
        :class:`LoopStep`.
    """

    def each(fn, in_axes=0):
        return jax.vmap(fn, in_axes=in_axes) if batched else fn

    dt = scenario.dt
    t = k.astype(dt.dtype) * dt
    obs, true_obs = each(observe, (0, 0, 0, None, 0))(scenario, usv, t, k, tether_prev)
    command, next_state = plan_fn(obs, state)
    done = each(enforce)(params, command, usv.heading, tether_prev, dt)
    r_tether, m = each(functools.partial(measure, config))(
        params, obs, true_obs, tether_prev, done.tether_length
    )
    velocity_cmd = done.speed[..., None] * unit(done.heading)
    move = functools.partial(usv_step, model)
    next_usv = each(move)(usv, done.speed, done.heading, scenario)
    return LoopStep(
        t, obs, true_obs, command, done, velocity_cmd, next_state, r_tether, m, next_usv
    )
