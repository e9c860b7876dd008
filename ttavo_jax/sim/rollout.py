"""Closed-loop simulation as ``lax.scan`` over time (docs/method.md §5).

Each step k (t_k = kΔt): the planner sees the state at t_k, then the USV, the HROV and
the obstacles move by Δt; the step is ``loop.closed_loop_step``, shared with the soft
rollout. The planner is the one ``config.planner`` names (``planners.registry``): its
``batch_step`` over the batch when it has one (TTA-VO's compacting engine,
``planners/tta_vo/batch.py``), else its ``step`` vmapped. The simulator measures the
metrics on the true state and enforces the limits (docs/planners.md).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.core.geometry import unit
from ttavo_jax.core.loop import LoopStep, closed_loop_step, initial_usv, observe
from ttavo_jax.core.metrics import RunMetrics
from ttavo_jax.core.types import MODE_NOMINAL, Config, Observation, Params, Scenario
from ttavo_jax.core.vehicles import UsvState
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.check import check_planner
from ttavo_jax.planners.registry import for_config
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
    v_cmd: jax.Array  # (K, 2) m/s, executed: u_cmd·(cos ψ_cmd, sin ψ_cmd)
    u_cmd: jax.Array  # (K,) m/s, executed speed command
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
    limit_violation: jax.Array  # (K,) bool, the command broke a limit (clipped)
    command_finite: jax.Array  # (K,) bool, the planner's command was finite
    diagnostics: dict  # the planner's other diagnostics, (K, …) each


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    usv: UsvState
    tether_length: jax.Array  # () m, L_tet^{k−1}, the simulator's own
    state: Any  # the planner's state
    metrics: RunMetrics


def first_observation(
    params: Params, scenario: Scenario
) -> tuple[UsvState, jax.Array, Observation]:
    """The USV at rest heading along the route, L = L0, and what the planner sees at
    t = 0 (one scenario)."""
    usv = initial_usv(scenario)
    length = jnp.asarray(params.tether_length_nominal, scenario.usv_position.dtype)
    obs, _ = observe(scenario, usv, jnp.zeros_like(scenario.dt), jnp.int32(0), length)
    return usv, length, obs


def initial_carry(planner: Planner, params: Params, scenario: Scenario) -> Carry:
    """:func:`first_observation`, ``planner.init`` on it, empty metrics."""
    usv, length, obs = first_observation(params, scenario)
    n = scenario.obstacles.length.shape[0]
    empty = RunMetrics.empty(n, scenario.usv_position.dtype)
    return Carry(usv, length, planner.init(params, obs), empty)


def standard_diagnostics(step: LoopStep) -> dict[str, jax.Array]:
    """The standard diagnostics of one batched step, with the defaults of
    docs/planners.md for a planner that does not report them."""
    diag = step.command.diagnostics
    diag = diag if isinstance(diag, dict) else {}
    length, prev = step.enforced.tether_length, step.obs.tether_length
    defaults = {
        "mode": lambda: jnp.full(length.shape, MODE_NOMINAL, jnp.int32),
        "release": lambda: length > prev,
        "velocity_nom": lambda: jnp.zeros_like(step.velocity_cmd),
        "in_risk": lambda: jnp.zeros_like(step.r_tether, bool),
        "r_disc": lambda: step.r_tether,
        "pre_empty": lambda: jnp.zeros(length.shape, bool),
        "window_overflow": lambda: jnp.zeros(length.shape, bool),
    }
    return {k: (diag[k] if k in diag else make()) for k, make in defaults.items()}


def _record(step: LoopStep, diag: dict[str, jax.Array]) -> Trajectory:
    """The :class:`Trajectory` row of one batched closed-loop step (B, …)."""
    obs, true_obs, m = step.obs, step.true_obs, step.metrics
    extra = step.command.diagnostics
    extra = extra if isinstance(extra, dict) else {}
    other = {k: v for k, v in extra.items() if k not in diag}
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
        v_nom=diag["velocity_nom"],
        v_cmd=step.velocity_cmd,
        u_cmd=step.enforced.speed,
        psi_cmd=step.enforced.heading,
        mode=diag["mode"],
        release=diag["release"],
        L_tet=step.enforced.tether_length,
        r_disc=diag["r_disc"],
        r_tether=step.r_tether,
        d_bd=m.d_bd,
        hull=m.hull,
        m_tet=m.m_tet,
        d_xy=m.d_xy,
        in_risk=diag["in_risk"],
        pre_empty=diag["pre_empty"],
        limit_violation=step.enforced.violation,
        command_finite=step.enforced.finite,
        diagnostics=other,
    )


def batch_plan_fn(planner: Planner, params: Params, dt: jax.Array, capacity: int):
    """``plan_fn(obs, state)`` over a batch: ``batch_step``, else ``step`` vmapped."""
    if planner.batch_step is not None:
        return lambda obs, state: planner.batch_step(
            params, obs, state, dt, capacity=capacity
        )
    step = jax.vmap(planner.step)
    return lambda obs, state: step(params, obs, state, dt)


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
    planner = for_config(config)
    plan = batch_plan_fn(planner, params, dt, capacity)

    def step(carry: Carry, k: jax.Array):
        now = closed_loop_step(
            plan,
            config,
            params,
            scenario,
            carry.usv,
            carry.tether_length,
            carry.state,
            k,
            model,
            True,
        )
        diag = standard_diagnostics(now)
        done = now.enforced
        metrics = jax.vmap(RunMetrics.update)(
            carry.metrics,
            now.metrics,
            done.tether_length,
            diag["release"],
            diag["mode"],
            dt,
            diag["window_overflow"],
            done.violation,
            ~done.finite,
            jnp.broadcast_to(k, dt.shape),
        )
        carry = Carry(now.usv, done.tether_length, now.state, metrics)
        return carry, (_record(now, diag) if record else None)

    carry0 = jax.vmap(functools.partial(initial_carry, planner))(params, scenario)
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
            The planner is the one ``config.planner`` names (``planners.registry``).
        record: static; also return the per-step :class:`Trajectory` (B, K, …).
        capacity: static compaction slots per round (default: B).

    Returns:
        (trajectory or None, per-run :class:`RunMetrics` with leading axis B).

    Raises:
        PlannerError: the planner cannot be loaded or breaks the interface.
    """
    batch = scenario.dt.shape[0]
    capacity = batch if capacity is None else max(1, min(int(capacity), batch))
    verify(config, params, scenario)
    return _rollout_batch(
        windowed(config, params), params, scenario, n_steps, model, record, capacity
    )


def verify(config: Config, params: Params, scenario: Scenario) -> None:
    """Check the planner ``config`` names against the interface before it runs.

    ``params`` and ``scenario`` have a leading batch axis; the check traces one
    scenario abstractly (``planners.check``), once per planner and input shapes.

    Raises:
        PlannerError: the planner cannot be loaded or breaks the interface.
    """
    one = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), params)
    sc = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), scenario)
    _verify_once(config, _signature(one), _signature(sc), one, sc)


def _signature(tree) -> tuple:
    leaves, treedef = jax.tree.flatten(tree)
    return (treedef, tuple((x.shape, str(x.dtype)) for x in leaves))


_VERIFIED: set = set()


def _verify_once(config, sig_p, sig_s, params, scenario) -> None:
    key = (for_config(config), config.planner, sig_p, sig_s)
    if key in _VERIFIED:
        return

    obs = jax.eval_shape(lambda p, s: first_observation(p, s)[2], params, scenario)
    check_planner(key[0], config.planner, params, obs, scenario.dt)
    _VERIFIED.add(key)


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
