"""Closed-loop simulation as ``lax.scan`` over time (docs/method.md §5).

Each step k (t_k = kΔt): the planner sees the state at t_k, then the USV, the HROV and
the obstacles move by Δt; the step is ``loop.closed_loop_step``, shared with the soft
rollout, with the hard planner of :func:`batch_planner` passed in.

The hard planner's batch engine (the prelude for every scenario, the candidate grid
only where v_nom is forbidden, compacted over (scenario, obstacle) pairs) is
``sim/batch_planner.py``; the per-scenario kernels stay vmapped, one scenario each.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ttavo_jax.core.geometry import unit
from ttavo_jax.core.loop import LoopStep, closed_loop_step, initial_state
from ttavo_jax.core.metrics import RunMetrics
from ttavo_jax.core.types import Config, Params, PlannerMemory, Scenario
from ttavo_jax.core.vehicles import UsvState
from ttavo_jax.planners.rh_search.search import RhMemory, rh_batch_planner
from ttavo_jax.planners.tta_vo.batch import batch_planner
from ttavo_jax.planners.tta_vo.planner import window_size


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Recorded steps, K along the leading axis; names as in the trajectory file.

    The file format is in docs/files.md.

    Index k is the state the planner saw at step k, and its decision.
    """

    t: jax.Array  # (K,) s
    p_usv: jax.Array  # (K, 3) m
    v_usv: jax.Array  # (K, 2) m/s, velocity at t_k
    p_hrov: jax.Array  # (K, 3) m
    v_hrov: jax.Array  # (K, 2) m/s
    route_dir: jax.Array  # (K, 2) HROV route direction at t_k
    p_obs: jax.Array  # (K, N, 3) m, true
    v_obs: jax.Array  # (K, N, 2) m/s, true
    p_obs_seen: jax.Array  # (K, N, 3) m, as seen by the planner (noise)
    v_obs_seen: jax.Array  # (K, N, 2) m/s, as seen by the planner (noise)
    psi_obs: jax.Array  # (K, N) rad
    v_nom: jax.Array  # (K, 2) m/s
    v_cmd: jax.Array  # (K, 2) m/s
    psi_cmd: jax.Array  # (K,) rad
    mode: jax.Array  # (K,) int32
    release: jax.Array  # (K,) bool
    L_tet: jax.Array  # (K,) m, after the update
    r_disc: jax.Array  # (K, N) m, the planner's radius
    r_tether: jax.Array  # (K, N) m, the tether-aware radius (metrics)
    d_bd: jax.Array  # (K, N) m
    hull: jax.Array  # (K, N) m, sd − r_hull
    m_tet: jax.Array  # (K,) m
    d_xy: jax.Array  # (K,) m
    in_risk: jax.Array  # (K, N) bool
    pre_empty: jax.Array  # (K,) bool, V_pre empty (False where v_nom was safe)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    usv: UsvState
    memory: PlannerMemory
    metrics: RunMetrics


def initial_carry(params: Params, scenario: Scenario, rh_search: bool = False) -> Carry:
    """USV at rest heading along the route (``loop.initial_state``), empty metrics.

    ``rh_search`` (static): the planner memory is ``rh_search.RhMemory``.
    """
    usv, memory = initial_state(params, scenario)
    if rh_search:
        memory = RhMemory.initial(params, -memory.separation_dir)
    n = scenario.obstacles.length.shape[0]
    return Carry(usv, memory, RunMetrics.empty(n, scenario.usv_position.dtype))


def _record(step: LoopStep) -> Trajectory:
    """The :class:`Trajectory` row of one batched closed-loop step (B, …)."""
    obs, true_obs, plan, m = step.obs, step.true_obs, step.plan, step.metrics
    return Trajectory(
        t=step.t,
        p_usv=obs.usv_position,
        v_usv=obs.usv_velocity,
        p_hrov=obs.hrov_position,
        v_hrov=obs.hrov_velocity,
        route_dir=obs.route_direction,
        p_obs=true_obs.position,
        v_obs=true_obs.velocity,
        p_obs_seen=obs.obstacles.position,
        v_obs_seen=obs.obstacles.velocity,
        psi_obs=true_obs.heading,
        v_nom=plan.pre.v_nom,
        v_cmd=plan.velocity_cmd,
        psi_cmd=plan.heading_cmd,
        mode=plan.mode,
        release=plan.pre.release,
        L_tet=plan.tether_length,
        r_disc=plan.r_disc,
        r_tether=step.r_tether,
        d_bd=m.d_bd,
        hull=m.hull,
        m_tet=m.m_tet,
        d_xy=m.d_xy,
        in_risk=plan.pre.in_risk,
        pre_empty=plan.pre_empty,
    )


@functools.partial(
    jax.jit, static_argnames=("config", "n_steps", "model", "record", "capacity")
)
def _rollout_batch(
    config: Config,
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str,
    record: bool,
    capacity: int,
):
    dt = scenario.dt  # (B,)
    rh = config.planner == "rh-search"
    if rh:
        plan = rh_batch_planner(config, params, dt)
    else:
        plan = batch_planner(config, params, dt, capacity)

    def step(carry: Carry, k: jax.Array):
        now = closed_loop_step(
            plan, config, params, scenario, carry.usv, carry.memory, k, model, True
        )
        p = now.plan
        metrics = jax.vmap(RunMetrics.update)(
            carry.metrics,
            now.metrics,
            p.tether_length,
            p.pre.release,
            p.mode,
            dt,
            p.window_overflow,
        )
        return Carry(now.usv, now.memory, metrics), (_record(now) if record else None)

    carry0 = jax.vmap(functools.partial(initial_carry, rh_search=rh))(params, scenario)
    carry, traj = jax.lax.scan(step, carry0, jnp.arange(n_steps))
    if record:
        traj = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), traj)
    return traj, jax.vmap(RunMetrics.finalize)(carry.metrics)


def windowed(config: Config, params: Params) -> Config:
    """``config`` with the heading window sized for ``params`` (full fan if traced).

    Call it outside ``vmap``/``grad`` with concrete parameters (any batch shape) to
    keep the fast path inside transformations.
    """
    if config.window_headings is not None:
        return config
    try:
        return config.replace(window_headings=window_size(params))
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return config  # traced parameters (e.g. under vmap/grad): evaluate the full fan


def rollout_batch(
    config: Config,
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    record: bool = False,
    capacity: int | None = None,
) -> tuple[Trajectory | None, RunMetrics]:
    """Simulate a batch of B scenarios, each with its own parameter point.

    Args:
        config: static planner options (``window_headings`` is sized from ``params``).
        params: traced parameters with a leading batch axis B on every leaf.
        scenario: traced scenarios with a leading batch axis B.
        n_steps: static number of steps K (duration/dt).
        model: static USV model, ``"kinematic"`` | ``"first-order"``.
        record: static; also return the per-step :class:`Trajectory` (B, K, …).
        capacity: static compaction slots per round (default: B).

    Returns:
        (trajectory or None, per-run :class:`RunMetrics` with leading axis B).
    """
    batch = scenario.dt.shape[0]
    capacity = batch if capacity is None else max(1, min(int(capacity), batch))
    return _rollout_batch(
        windowed(config, params), params, scenario, n_steps, model, record, capacity
    )


def rollout(
    config: Config,
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    record: bool = True,
) -> tuple[Trajectory | None, RunMetrics]:
    """Simulate ``n_steps`` planner steps of one scenario (a batch of one).

    Returns:
        (trajectory (K, …) or None, per-run :class:`RunMetrics`).
    """
    expand = functools.partial(jax.tree.map, lambda x: jnp.asarray(x)[None])
    traj, metrics = rollout_batch(
        config, expand(params), expand(scenario), n_steps, model, record, 1
    )
    squeeze = functools.partial(jax.tree.map, lambda x: x[0])
    return (squeeze(traj) if record else None), squeeze(metrics)


def obstacle_velocity(speed: jax.Array, heading: jax.Array) -> jax.Array:
    """(…, 2) m/s from speed (…) m/s and heading (…) rad."""
    return jnp.asarray(speed)[..., None] * unit(heading)
