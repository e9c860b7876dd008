"""Throughput benchmark: closed-loop scenario-steps/s of the batch engine (issue 5).

``ttavo bench`` measures, for the paper configuration (N_ψ × N_u = 150 × 13, three
vessels, N_z = 10, N_θ = 360, Δt = 0.1 s, default ``Config``/``Params``):

* ``planner-step`` — one batched planner step (vmapped ``planner.prelude``, the
  compacted ``planner.evade`` of ``rollout._compacted_evasion``, vmapped
  ``planner.finish``) on a batch of states recorded in closed-loop runs of the same
  encounters, so that the fraction needing the candidate grid is the one the
  simulator meets;
* ``rollout`` — ``rollout.rollout_batch(…, record=False)`` over K steps (metrics
  included) on :func:`encounter_batch` scenarios: the paper's encounter with the
  three vessels moved so that it happens within the first 30 s;
* the same closed loop as plain NumPy (:func:`numpy_rollout`: one scenario, the
  candidates vectorised, a Python loop over steps), the reference for the speed-up
  (it takes the JAX rollout's decisions, tests/test_bench.py) and the source of the
  planner-step states.

Compile time (``lower`` + ``compile``) and steady-state throughput (median of ≥ 3
timed calls after a warm-up call, ``block_until_ready``) are reported separately.
``ttavo bench --profile`` times the parts of one step separately at one batch size and
counts the flops of each part (a jaxpr walk, cross-checked with XLA's cost analysis)
for a roofline estimate.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.metrics import METRIC_ITERATIONS, RunMetrics, step_metrics
from ttavo_jax.core.planner import (
    evade,
    finish,
    planner_radius,
    prelude,
    window_size,
)
from ttavo_jax.sim.rollout import (
    _compacted_evasion,
    observe,
    rollout_batch,
    windowed,
)
from ttavo_jax.core.types import (
    MODE_EMERGENCY,
    MODE_EVASIVE,
    MODE_NOMINAL,
    Config,
    Observation,
    Obstacles,
    Params,
    PlannerMemory,
    Scenario,
)
from ttavo_jax.core.vehicles import UsvState, usv_step
from ttavo_jax.core.vo import (
    candidate_speeds,
    candidate_velocities,
    forbidden,
    obstacle_frames,
    risk_set,
    velocity_clearance,
)

DEFAULT_BATCHES = (1, 64, 1024, 4096)
DEFAULT_STEPS = 300  # K: 30 s at Δt = 0.1 s
DEFAULT_CAPACITY = 64  # compaction slots (README "Cost of one planner step", item 4)
DEFAULT_SEED = 0
MODES_CHUNK = 128  # scenarios per run when counting the rollout modes
NUMPY_SCENARIOS = 16  # NumPy reference runs: timed, and the planner-step states
PROFILE_BATCH = 1024
PROFILE_ROUNDS = 3  # interleaved timing rounds of the profile

# Closest-approach times (s) of the three paper vessels to the USV's straight path
# (x = 1.2 t), drawn per scenario: vessel 1 (head-on) enters the 30 m risk set at
# 5-20 s, vessel 2 (crossing) and vessel 3 (overtaken) follow.
CPA_TIME_RANGES = ((20.0, 35.0), (25.0, 45.0), (35.0, 60.0))
MISS_DISTANCE = 4.0  # m, |lateral offset| at closest approach, uniform in ±
HEADING_JITTER_DEG = 10.0  # uniform in ±
SPEED_JITTER = (0.8, 1.2)  # factor on each vessel's paper speed
USV_NOMINAL_SPEED = 1.2  # m/s, the USV's speed when tracking the HROV (u0)


# --------------------------------------------------------------------------------------
# Scenarios and planner states.


def paper_simulation(dtype: Any):
    """The paper scenario (SPEC §4) built with three obstacle slots."""
    from ttavo_jax.config.scenario import paper_scenario
    from ttavo_jax.sim.build import build

    return build(paper_scenario(), max_obstacles=3, dtype=dtype)


def encounter_batch(
    n: int, dtype: Any = jnp.float32, seed: int = DEFAULT_SEED
) -> tuple[Config, Params, Scenario]:
    """n paper-like encounters whose three vessels meet the USV within ~60 s.

    The paper scenario with each vessel moved along its track, and off it by up to
    ±``MISS_DISTANCE``, so that it would pass closest to a USV cruising along +x at
    1.2 m/s at a time drawn from ``CPA_TIME_RANGES``; headings jittered by ±10°,
    speeds by ×[0.8, 1.2]. Sizes, the HROV, the route and all parameters are the
    paper's. Fixed ``seed``: the same n scenarios every run (scenario i does not
    depend on n).

    Returns:
        (static config, params (n, …), scenarios (n, …)).
    """
    sim = paper_simulation(dtype)
    base = sim.scenario.obstacles
    speed0 = np.linalg.norm(np.asarray(base.velocity, np.float64), axis=-1)
    heading0 = np.asarray(base.heading, np.float64)
    n_obs = speed0.shape[0]
    draws = []
    for i in range(n):  # one generator per scenario: scenario i independent of n
        rng = np.random.default_rng([seed, i])
        cpa = np.array([rng.uniform(lo, hi) for lo, hi in CPA_TIME_RANGES])
        jitter = rng.uniform(-HEADING_JITTER_DEG, HEADING_JITTER_DEG, n_obs)
        factor = rng.uniform(*SPEED_JITTER, n_obs)
        miss = rng.uniform(-MISS_DISTANCE, MISS_DISTANCE, n_obs)
        draws.append((cpa, jitter, factor, miss))
    cpa, jitter, factor, miss = (np.stack(x) for x in zip(*draws, strict=True))
    heading = heading0 + np.deg2rad(jitter)
    velocity = (speed0 * factor)[..., None] * np.stack(
        [np.cos(heading), np.sin(heading)], -1
    )
    meet = np.stack([USV_NOMINAL_SPEED * cpa, np.zeros_like(cpa)], -1)
    rel = velocity - np.array([USV_NOMINAL_SPEED, 0.0])
    normal = np.stack([-rel[..., 1], rel[..., 0]], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    start_xy = meet + miss[..., None] * normal - velocity * cpa[..., None]
    position = np.concatenate([start_xy, np.zeros(start_xy.shape[:-1] + (1,))], -1)

    def batch(x):
        x = np.asarray(x)
        return jnp.asarray(np.broadcast_to(x, (n,) + x.shape))

    scenario = jax.tree.map(batch, sim.scenario)
    obstacles = dataclasses.replace(
        scenario.obstacles,
        position=jnp.asarray(position, dtype),
        velocity=jnp.asarray(velocity, dtype),
        heading=jnp.asarray(heading, dtype),
    )
    scenario = dataclasses.replace(scenario, obstacles=obstacles)
    return sim.config, jax.tree.map(batch, sim.params), scenario


def planner_inputs(
    traj: Any, scenario: Scenario, params: Params
) -> tuple[Observation, PlannerMemory]:
    """The planner's inputs at every recorded step (B, K, …), from the trajectory alone.

    Observation: the recorded USV/HROV state, route direction and the obstacles as the
    planner saw them (sizes and ``active`` from ``scenario``). Memory (SPEC §7 index
    rule): L_prev = L_tet[k−1] (L0 at k = 0), ψ_cmd_prev = psi_cmd[k−1] (the route
    direction at k = 0), e_UH = the last valid USV−HROV direction before step k
    (−route direction initially, SPEC §3.5).
    """
    dtype = jnp.asarray(traj.p_usv).dtype
    p_usv = np.asarray(traj.p_usv)
    p_hrov = np.asarray(traj.p_hrov)
    n, k_steps = p_usv.shape[:2]
    route0 = np.stack(
        [_np_route(_NpRoute(*x))[3] for x in _route_fields(scenario, dtype)]
    ).astype(dtype)
    heading0 = np.asarray(jnp.arctan2(route0[:, 1], route0[:, 0]))  # as the planner
    # e_UH memory: sep[k] is the direction the planner used at step k − 1.
    delta = p_usv[..., :2] - p_hrov[..., :2]
    d_xy = np.sqrt(np.sum(delta * delta, -1))
    sep = np.empty((n, k_steps, 2), dtype)
    last = -route0
    for k in range(k_steps):
        sep[:, k] = last
        ok = d_xy[:, k] > 0
        unit = delta[:, k] / np.where(ok, d_xy[:, k], 1.0)[:, None]
        last = np.where(ok[:, None], unit, last)

    def shift(x, first):
        x = np.asarray(x)
        first = np.broadcast_to(np.asarray(first, x.dtype)[..., None], (n, 1))
        return jnp.asarray(np.concatenate([first, x[:, :-1]], axis=1))

    memory = PlannerMemory(
        tether_length=shift(traj.L_tet, params.tether_length_nominal),
        heading_cmd=shift(traj.psi_cmd, heading0),
        separation_dir=jnp.asarray(sep),
    )

    def per_step(x):
        x = np.asarray(x)
        return jnp.asarray(np.broadcast_to(x[:, None], (n, k_steps) + x.shape[1:]))

    ob = scenario.obstacles
    obstacles = Obstacles(
        jnp.asarray(traj.p_obs_seen),
        jnp.asarray(traj.v_obs_seen),
        jnp.asarray(traj.psi_obs),
        per_step(ob.length),
        per_step(ob.beam),
        per_step(ob.draft),
        per_step(ob.active),
    )
    obs = Observation(
        jnp.asarray(traj.p_usv),
        jnp.asarray(traj.v_usv),
        jnp.asarray(traj.p_hrov),
        jnp.asarray(traj.v_hrov),
        jnp.asarray(traj.route_dir),
        obstacles,
    )
    return obs, memory


@dataclasses.dataclass(frozen=True)
class StateBatch:
    """Recorded closed-loop planner states, flattened to one axis S."""

    config: Config  # windowed
    params: Params  # (S, …)
    obs: Observation  # (S, …)
    memory: PlannerMemory  # (S, …)
    dt: jax.Array  # (S,)
    scenario: Scenario  # (S, …), the scenario each state comes from
    step: jax.Array  # (S,) int32, step index k
    usv_heading: jax.Array  # (S,) rad, the USV heading at k (kinematic: ψ_cmd[k−1])

    def take(self, index: np.ndarray) -> StateBatch:
        pick = functools.partial(
            jax.tree.map, lambda x: jnp.asarray(np.asarray(x)[index])
        )
        return dataclasses.replace(
            self,
            params=pick(self.params),
            obs=pick(self.obs),
            memory=pick(self.memory),
            dt=pick(self.dt),
            scenario=pick(self.scenario),
            step=pick(self.step),
            usv_heading=pick(self.usv_heading),
        )

    @property
    def size(self) -> int:
        return int(self.dt.shape[0])


def recorded_states(
    n_scenarios: int, n_steps: int, dtype: Any, seed: int = DEFAULT_SEED
) -> tuple[StateBatch, np.ndarray, dict[str, Any]]:
    """Closed-loop planner states of ``n_scenarios`` encounters × ``n_steps`` steps.

    The closed loops run in the NumPy reference (:func:`numpy_rollout`, float64; the
    same decisions as the JAX rollout), which is timed on the way.

    Returns:
        (the states in ``dtype``, flattened to S = n_scenarios·n_steps; the modes
        (n_scenarios, n_steps); the NumPy reference's timing record).
    """
    config, params, scenario = encounter_batch(
        n_scenarios, jnp.result_type(float), seed
    )
    config = config.replace(window_headings=window_size(params))
    params_np = jax.tree.map(np.asarray, params)
    scenario_np = jax.tree.map(np.asarray, scenario)
    t0, cpu0 = time.perf_counter(), time.process_time()
    runs = [
        numpy_rollout(config, params_np, scenario_np, n_steps, i)
        for i in range(n_scenarios)
    ]
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    traj = SimpleNamespace(**{k: np.stack([r[k] for r in runs]) for k in runs[0]})
    modes = traj.mode
    reference = {
        "steps_per_s": n_scenarios * n_steps / elapsed,
        "cpu_per_wall": cpu / elapsed,
        "steps_per_cpu_s": n_scenarios * n_steps / cpu,
        "scenarios": n_scenarios,
        "steps": n_steps,
        "dtype": "float64",
        "grid_fraction": float(np.mean(modes != MODE_NOMINAL)),
    }
    np_dtype = np.dtype(jnp.dtype(dtype).name)

    def cast(x):
        x = np.asarray(x)
        return jnp.asarray(x.astype(np_dtype) if x.dtype.kind == "f" else x)

    params, scenario = jax.tree.map(cast, (params, scenario))
    for name in ("p_usv", "v_usv", "p_hrov", "v_hrov", "route_dir", "p_obs_seen"):
        setattr(traj, name, getattr(traj, name).astype(np_dtype))
    for name in ("v_obs_seen", "psi_obs", "L_tet", "psi_cmd"):
        setattr(traj, name, getattr(traj, name).astype(np_dtype))
    obs, memory = planner_inputs(traj, scenario, params)

    def flat(x):
        x = np.asarray(x)
        return jnp.asarray(x.reshape((-1,) + x.shape[2:]))

    def per_step(x):
        x = np.asarray(x)
        return flat(np.broadcast_to(x[:, None], (n_scenarios, n_steps) + x.shape[1:]))

    steps = np.broadcast_to(np.arange(n_steps, dtype=np.int32), modes.shape)
    states = StateBatch(
        config=config,
        params=jax.tree.map(per_step, params),
        obs=jax.tree.map(flat, obs),
        memory=jax.tree.map(flat, memory),
        dt=per_step(scenario.dt),
        scenario=jax.tree.map(per_step, scenario),
        step=jnp.asarray(steps.reshape(-1)),
        usv_heading=flat(memory.heading_cmd),
    )
    return states, modes, reference


# --------------------------------------------------------------------------------------
# The benchmarked functions.


@functools.partial(jax.jit, static_argnames=("config", "capacity"))
def planner_step(
    config: Config,
    params: Params,
    obs: Observation,
    memory: PlannerMemory,
    dt: jax.Array,
    capacity: int,
):
    """One batched planner step as the simulator runs it (leading axis B everywhere).

    vmapped ``prelude``, the compacted ``evade`` (``capacity`` slots per round) and
    vmapped ``finish``.

    Returns:
        (v_cmd (B, 2), ψ_cmd (B,), mode (B,), next memory, window_overflow (B,)).
    """
    pre = jax.vmap(functools.partial(prelude, config))(params, obs, memory, dt)
    ev_v, has_choice, _, overflow = _compacted_evasion(
        config, params, obs, memory, pre, capacity
    )
    v_cmd, heading_cmd, _, mode, next_memory = jax.vmap(finish)(
        pre, ev_v, has_choice, memory
    )
    return v_cmd, heading_cmd, mode, next_memory, overflow


_rollout_jit = jax.jit(
    rollout_batch, static_argnames=("config", "n_steps", "model", "record", "capacity")
)


@dataclasses.dataclass(frozen=True)
class Timing:
    compile_s: float  # lower + compile
    median_s: float  # steady state, one call
    best_s: float
    repeats: int
    cpu_per_wall: float  # process CPU time / wall time over the timed calls


def time_compiled(
    jitted: Callable,
    static_prefix: tuple,
    args: tuple,
    static: dict[str, Any],
    repeats: int = 3,
    min_time_s: float = 1.0,
    max_repeats: int = 50,
) -> tuple[Timing, Any]:
    """Compile ``jitted(*static_prefix, *args, **static)`` ahead of time, then time it.

    One untimed warm-up call follows the compilation; then at least ``repeats``
    timed calls, more while their total is below ``min_time_s``.

    Returns:
        (the timing, the output of the warm-up call).
    """
    t0 = time.perf_counter()
    compiled = jitted.lower(*static_prefix, *args, **static).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))
    times: list[float] = []
    cpu0 = time.process_time()  # all threads of this process
    while len(times) < repeats or (
        sum(times) < min_time_s and len(times) < max_repeats
    ):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    cpu_per_wall = (time.process_time() - cpu0) / sum(times)
    timing = Timing(
        compile_s, statistics.median(times), min(times), len(times), cpu_per_wall
    )
    return timing, out


def time_function(
    fn: Callable, args: tuple, repeats: int = 5, min_time_s: float = 0.3
) -> tuple[float, float, float]:
    """(median, best) wall time (s) of ``fn(*args)`` (jitted; compiled by a first
    call), over ≥ ``repeats`` calls and ≥ ``min_time_s`` in total, and the process
    CPU time per wall time during them."""
    jax.block_until_ready(fn(*args))
    times: list[float] = []
    cpu0 = time.process_time()
    while len(times) < repeats or (sum(times) < min_time_s and len(times) < 200):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    cpu_per_wall = (time.process_time() - cpu0) / sum(times)
    return statistics.median(times), min(times), cpu_per_wall


# --------------------------------------------------------------------------------------
# NumPy reference: the same closed loop, one scenario, candidates vectorised.


def _np_norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1))


def np_ellipse_foot(px, py, a, b, iterations: int, bisections: int):
    """NumPy mirror of ``geometry.ellipse_foot`` (signed distance only)."""
    swap = b > a
    major, minor = np.maximum(a, b), np.minimum(a, b)
    p0 = np.where(swap, py, px)
    p1 = np.where(swap, px, py)
    y0, y1 = np.abs(p0), np.abs(p1)
    c = (major - minor) * (major + minor)
    g0_num = major * y0
    u = np.maximum(g0_num - c, minor * y1)
    u_ok = u > 0
    u = np.where(u_ok, u, 1.0)
    g1_num = np.where(u_ok, minor * y1, 0.0)
    hi = np.sqrt(g0_num * g0_num + g1_num * g1_num) + minor * minor
    hi = np.maximum(hi, u)
    lo = u
    for _ in range(bisections):
        mid = np.sqrt(lo * hi)
        g0, g1 = g0_num / (mid + c), g1_num / mid
        left = g0 * g0 + g1 * g1 - 1.0 >= 0
        lo, hi = np.where(left, mid, lo), np.where(left, hi, mid)
    u = lo
    for _ in range(iterations):
        s, r = 1.0 / (u + c), 1.0 / u
        g0, g1 = g0_num * s, g1_num * r
        f = g0 * g0 + g1 * g1 - 1.0
        half_slope = g0 * g0 * s + g1 * g1 * r
        half_slope = np.where(half_slope > 0, half_slope, 1.0)
        u = np.maximum(u + 0.5 * f / half_slope, 0.5 * u)
    x0 = major * g0_num / (u + c)
    x1 = minor * g1_num / u
    use_axis = (y1 <= 0) & ~u_ok
    c_safe = np.where(c > 0, c, 1.0)
    ax0 = np.minimum(np.where(c > 0, major * g0_num / c_safe, 0.0), major)
    ax1 = minor * np.sqrt(np.maximum(1.0 - (ax0 / major) ** 2, 0.0))
    x0 = np.where(use_axis, ax0, x0)
    x1 = np.where(use_axis, ax1, x1)
    d0, d1 = y0 - x0, y1 - x1
    dist = np.sqrt(d0 * d0 + d1 * d1)
    inside = (y0 / major) ** 2 + (y1 / minor) ** 2 < 1.0
    return np.where(inside, -dist, dist)


def np_segment_clearance(r0x, r0y, wx, wy, horizon, a, b, radius, sd0, it, bis):
    """NumPy mirror of ``vo.segment_clearance_xy``."""
    q0x, q0y, q1x, q1y = r0x / a, r0y / b, wx / a, wy / b
    qa = q1x * q1x + q1y * q1y
    qb = q0x * q1x + q0y * q1y
    qa_ok = qa > 0
    tau_c = np.where(qa_ok, -qb / np.where(qa_ok, qa, 1.0), 0.0)
    tau_c = np.clip(tau_c, 0.0, horizon)
    qx, qy = q0x + tau_c * q1x, q0y + tau_c * q1y
    rho_min = np.sqrt(qx * qx + qy * qy)
    enters = rho_min <= 1.0
    inside_value = (rho_min - 1.0) * np.minimum(a, b)
    sd_end = np_ellipse_foot(r0x + horizon * wx, r0y + horizon * wy, a, b, it, bis)
    speed_sq = wx * wx + wy * wy
    w_ok = speed_sq > 0
    speed = np.sqrt(np.where(w_ok, speed_sq, 1.0))
    nx, ny = -wy / speed, wx / speed
    s = nx * r0x + ny * r0y
    support = np.sqrt(np.maximum((a * nx) ** 2 + (b * ny) ** 2, 1e-30))
    line_dist = np.abs(s) - support
    sign = np.where(s < 0, -1.0, 1.0) / support
    tx, ty = sign * a * a * nx, sign * b * b * ny
    tau_star = ((tx - r0x) * wx + (ty - r0y) * wy) / np.where(w_ok, speed_sq, 1.0)
    touch_tol = 1e-5 * (np.abs(s) + support)
    interior = w_ok & (line_dist >= -touch_tol) & (tau_star > 0) & (tau_star < horizon)
    outside_value = np.minimum(
        np.minimum(sd0, sd_end),
        np.where(interior, np.maximum(line_dist, 0.0), np.inf),
    )
    return np.where(enters, inside_value, outside_value) - radius


def np_disc_radius(p_u, p_h, length, draft, margin, r_safe, n_layers, n_theta):
    """NumPy mirror of ``envelope.disc_radius`` (sampled mode), (N,) m."""
    delta = p_h - p_u
    d = float(_np_norm(delta))
    axis = delta / d if d > 0 else np.array([0.0, 0.0, -1.0])
    if length <= d:
        a, b2 = d / 2, 0.0
    else:
        a, b2 = length / 2, (length * length - d * d) / 4
    b = max(math.sqrt(max(b2, 0.0)), 1e-6)
    a = max(a, b)
    center = (p_u + p_h) / 2
    depths = -draft[:, None] * (np.arange(n_layers) / (n_layers - 1))
    h = float(_np_norm(axis[:2]))
    ez = axis[2]
    e1 = axis[:2] / h if h > 1e-12 else np.array([1.0, 0.0])
    lam = max(a * a * ez * ez + b * b * h * h, 1e-300)
    zeta = depths - center[2]
    rho = 1.0 - zeta * zeta / lam
    nonempty = rho >= 0
    rho_c = np.maximum(rho, 0.0)
    s1 = np.sqrt(rho_c * a * a * b * b / lam)
    s2 = b * np.sqrt(rho_c)
    alpha0 = (a * a - b * b) * ez * h * zeta / lam
    w1 = np.dot(center[:2] - p_u[:2], e1) + alpha0
    c_min = math.cos(2 * math.pi * (n_theta // 2) / n_theta)
    f1 = (w1 + s1) ** 2 + (s2 * s2) * 0.0
    f2 = (w1 + s1 * c_min) ** 2 + (s2 * s2) * (1.0 - c_min * c_min)
    r = np.where(nonempty, np.sqrt(np.maximum(f1, f2)), -np.inf)
    return np.maximum(np.max(r, axis=-1) + margin, r_safe)


def _np_wrap(angle):
    wrapped = np.remainder(angle + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


@dataclasses.dataclass
class _NpScenario:
    """One scenario and its parameters as NumPy values (float64)."""

    p: dict[str, float]
    dt: float
    usv_position: np.ndarray
    hrov_depth: float
    route: np.ndarray
    route_count: int
    hrov_speed: float
    obs_position: np.ndarray
    obs_velocity: np.ndarray
    obs_heading: np.ndarray
    obs_length: np.ndarray
    obs_beam: np.ndarray
    obs_draft: np.ndarray
    obs_active: np.ndarray
    current: np.ndarray


def _np_scenario(params: Params, scenario: Scenario, index: int) -> _NpScenario:
    def get(x):
        return np.asarray(x[index], np.float64)

    noise = np.asarray(scenario.obstacle_noise[index])
    if np.any(noise != 0):
        raise ValueError("the NumPy reference supports noise-free scenarios only")
    ob = scenario.obstacles
    return _NpScenario(
        p={k: float(v[index]) for k, v in dataclasses.asdict(params).items()},
        dt=float(scenario.dt[index]),
        usv_position=get(scenario.usv_position),
        hrov_depth=float(scenario.hrov_position[index, 2]),
        route=get(scenario.route),
        route_count=int(scenario.route_count[index]),
        hrov_speed=float(scenario.hrov_speed[index]),
        obs_position=get(ob.position),
        obs_velocity=get(ob.velocity),
        obs_heading=get(ob.heading),
        obs_length=get(ob.length),
        obs_beam=get(ob.beam),
        obs_draft=get(ob.draft),
        obs_active=np.asarray(ob.active[index], bool),
        current=get(scenario.current),
    )


@dataclasses.dataclass
class _NpRoute:
    route: np.ndarray  # (R, 2) m
    route_count: int


def _route_fields(scenario: Scenario, dtype: Any):
    route = np.asarray(scenario.route, dtype)
    count = np.asarray(scenario.route_count)
    return [(route[i], int(count[i])) for i in range(route.shape[0])]


def _np_route(sc: _NpScenario | _NpRoute):
    """Route arc lengths (R,), segment directions (R−1, 2), real segments, first dir."""
    seg = sc.route[1:] - sc.route[:-1]
    lengths = _np_norm(seg)
    lengths = np.where(np.arange(seg.shape[0]) < sc.route_count - 1, lengths, 0.0)
    ok = lengths > 0
    dirs = np.where(ok[:, None], seg / np.where(ok, lengths, 1.0)[:, None], 0.0)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    first = dirs[np.argmax(ok)] if np.any(ok) else np.array([1.0, 0.0])
    return cum, dirs, ok, first


def numpy_rollout(
    config: Config, params: Params, scenario: Scenario, n_steps: int, index: int = 0
) -> dict[str, np.ndarray]:
    """The closed loop of ``rollout_batch`` for scenario ``index``, in plain NumPy.

    Mirrors the JAX math step by step (float64): observe (HROV route, constant-velocity
    obstacles; noise-free scenarios only), prelude (LOS, r_disc, obstacle frames, risk
    set, VO of v_nom, tether rule), evade on the same heading window (only when v_nom
    is forbidden), finish, the per-step metrics and the kinematic USV update. The
    default paper options only (tta-vo, starboard fan, sampled envelope, centre risk
    screening, emergency stop, hard tether constraint).

    Returns:
        per step (K, …), named as ``rollout.Trajectory``: the state the planner saw
        (p_usv, v_usv, p_hrov, v_hrov, route_dir, p_obs_seen, v_obs_seen, psi_obs)
        and its decision (v_nom, mode, v_cmd, psi_cmd, L_tet, release, r_disc), d_bd,
        m_tet.
    """
    paper = Config(window_headings=config.window_headings)
    if dataclasses.replace(config, window_headings=None) != dataclasses.replace(
        paper, window_headings=None
    ):
        raise ValueError("the NumPy reference implements the default Config only")
    with np.errstate(divide="ignore", invalid="ignore"):
        return _numpy_rollout(config, params, scenario, n_steps, index)


def _numpy_rollout(config, params, scenario, n_steps, index):
    sc = _np_scenario(params, scenario, index)
    p = sc.p
    dt = sc.dt
    cum, dirs, seg_ok, route0 = _np_route(sc)
    total = cum[-1]
    n_fan = config.heading_samples
    width = n_fan if config.window_headings is None else config.window_headings
    width = min(width, n_fan)
    fan = np.arange(n_fan) * np.deg2rad(p["heading_resolution_deg"])
    n_u = config.speed_samples
    frac = np.linspace(0.0, 1.0, n_u) if n_u > 1 else np.zeros(1)
    speeds = p["speed_min"] + frac * (p["speed_max"] - p["speed_min"])
    a_obs = math.sqrt(3.0) * sc.obs_length / 2
    b_obs = math.sqrt(3.0) * sc.obs_beam / 2
    cos_h, sin_h = np.cos(sc.obs_heading), np.sin(sc.obs_heading)
    it, bis = config.vo_newton_iterations, config.vo_bisections
    margin = config.vo_margin

    def clearance(r_disc, sd0, r0, vx, vy):
        # obstacles on the first axis, candidates on the last one
        col = lambda x: x[:, None]  # noqa: E731
        wx = vx[None, :] - col(sc.obs_velocity[:, 0])
        wy = vy[None, :] - col(sc.obs_velocity[:, 1])
        c, s = col(cos_h), col(sin_h)
        return np_segment_clearance(
            col(r0[:, 0]),
            col(r0[:, 1]),
            c * wx + s * wy,
            -s * wx + c * wy,
            p["horizon"],
            col(a_obs),
            col(b_obs),
            col(r_disc),
            col(sd0),
            it,
            bis,
        )  # (N, M)

    usv_p = sc.usv_position.copy()
    usv_v = np.zeros(2)
    tether = p["tether_length_nominal"]
    heading_prev = math.atan2(route0[1], route0[0])
    sep_prev = -route0
    names = (
        "p_usv", "v_usv", "p_hrov", "v_hrov", "route_dir", "p_obs_seen",
        "v_obs_seen", "psi_obs", "v_nom", "mode", "v_cmd", "psi_cmd", "L_tet",
        "release", "r_disc", "d_bd", "m_tet",
    )  # fmt: skip
    out: dict[str, list] = {k: [] for k in names}
    for k in range(n_steps):
        t = float(k) * dt
        # observe: HROV on its route, obstacles at constant velocity
        s_arc = min(max(sc.hrov_speed * t, 0.0), total)
        valid = seg_ok & (cum[:-1] <= s_arc)
        if np.any(valid):
            idx = len(valid) - 1 - int(np.argmax(valid[::-1]))
            direction = dirs[idx]
            hrov_xy = sc.route[idx] + (s_arc - cum[idx]) * direction
        else:
            direction, hrov_xy = route0, sc.route[0]
        moving = s_arc < total and sc.hrov_speed > 0
        hrov_v = (sc.hrov_speed if moving else 0.0) * direction
        hrov_p = np.array([hrov_xy[0], hrov_xy[1], sc.hrov_depth])
        obs_xy = sc.obs_position[:, :2] + t * sc.obs_velocity
        usv_xy = usv_p[:2]

        # prelude
        to_hrov = hrov_p[:2] - usv_xy
        d_xy = float(_np_norm(to_hrov))
        dx, dy = (to_hrov[0], to_hrov[1]) if d_xy > 0 else (direction[0], direction[1])
        heading_nom = math.atan2(dy, dx)
        u_nom = min(
            max(
                p["cruise_speed"]
                + p["distance_gain"] * (d_xy - p["tracking_distance"]),
                p["speed_min"],
            ),
            p["speed_max"],
        )
        v_nom = u_nom * np.array([math.cos(heading_nom), math.sin(heading_nom)])
        distance_3d = float(_np_norm(hrov_p - usv_p))
        e_uh = -to_hrov / d_xy if d_xy > 0 else sep_prev
        r_disc = np_disc_radius(
            usv_p,
            hrov_p,
            tether,
            sc.obs_draft,
            p["sampling_margin"],
            p["usv_safety_radius"],
            config.depth_layers,
            config.boundary_samples,
        )
        rel = usv_xy - obs_xy
        r0 = np.stack(
            [
                cos_h * rel[:, 0] + sin_h * rel[:, 1],
                -sin_h * rel[:, 0] + cos_h * rel[:, 1],
            ],
            -1,
        )
        sd0 = np_ellipse_foot(r0[:, 0], r0[:, 1], a_obs, b_obs, 8, 6)
        in_risk = (_np_norm(obs_xy - usv_xy) < p["risk_distance"]) & sc.obs_active
        clear_nom = clearance(r_disc, sd0, r0, v_nom[:1], v_nom[1:])  # (N, 1)
        nominal_safe = not np.any((clear_nom[:, 0] <= margin) & in_risk)
        release = (not nominal_safe) and distance_3d >= p["release_threshold"] * tether
        released = min(p["tether_length_max"], tether + p["release_rate"] * dt)
        if release:
            new_tether = released
        elif nominal_safe and tether > p["tether_length_nominal"]:
            new_tether = max(
                p["tether_length_nominal"], tether - p["recovery_rate"] * dt
            )
        else:
            new_tether = tether

        if nominal_safe:
            v_cmd, mode = v_nom, MODE_NOMINAL
        else:  # evade
            height = abs(usv_p[2] - hrov_p[2])
            reach = max(released * released - height * height, 0.0)
            c_xy = (math.sqrt(reach) - d_xy) / dt
            headings = heading_nom - fan
            adm = np.abs(_np_wrap(headings - heading_prev)) <= p["heading_step_max"]
            start = min(max(int(np.argmax(adm)), 0), n_fan - width)
            win = headings[start : start + width]
            adm = adm[start : start + width]
            vx = (np.cos(win)[:, None] * speeds[None, :]).reshape(-1)
            vy = (np.sin(win)[:, None] * speeds[None, :]).reshape(-1)
            clear = clearance(r_disc, sd0, r0, vx, vy)  # (N, M)
            forb = np.any((clear <= margin) & in_risk[:, None], axis=0)
            pre_set = np.repeat(adm, speeds.shape[0]) & ~forb
            if release:
                excess = (vx - hrov_v[0]) * e_uh[0] + (vy - hrov_v[1]) * e_uh[1] - c_xy
                safe = pre_set & (excess <= 0)
            else:
                safe = pre_set
            cost = p["weight_tracking"] * ((vx - v_nom[0]) ** 2 + (vy - v_nom[1]) ** 2)
            cost = cost + p["weight_smoothness"] * (
                (vx - usv_v[0]) ** 2 + (vy - usv_v[1]) ** 2
            )
            norm_nom = math.sqrt(v_nom[0] * v_nom[0] + v_nom[1] * v_nom[1])
            cost = (
                cost + p["weight_speed"] * (np.sqrt(vx * vx + vy * vy) - norm_nom) ** 2
            )
            if np.any(safe):
                best = int(np.argmin(np.where(safe, cost, np.inf)))
                v_cmd, mode = np.array([vx[best], vy[best]]), MODE_EVASIVE
            else:
                v_cmd, mode = np.zeros(2), MODE_EMERGENCY

        # finish
        speed_cmd = float(_np_norm(v_cmd))
        heading_cmd = math.atan2(v_cmd[1], v_cmd[0]) if speed_cmd > 0 else heading_prev

        # metrics (true state; tta-vo: r_tether = r_disc)
        sd = np_ellipse_foot(
            r0[:, 0], r0[:, 1], a_obs, b_obs, METRIC_ITERATIONS, 6
        )  # noise-free: the planner's r0 is the true one
        out["d_bd"].append(np.where(sc.obs_active, sd - r_disc, np.inf))
        out["m_tet"].append(new_tether - distance_3d)
        obs_p = np.concatenate([obs_xy, sc.obs_position[:, 2:]], axis=-1)
        for name, value in (
            ("p_usv", usv_p),
            ("v_usv", usv_v),
            ("p_hrov", hrov_p),
            ("v_hrov", hrov_v),
            ("route_dir", direction),
            ("p_obs_seen", obs_p),
            ("v_obs_seen", sc.obs_velocity),
            ("psi_obs", sc.obs_heading),
            ("v_nom", v_nom),
            ("mode", mode),
            ("v_cmd", v_cmd),
            ("psi_cmd", heading_cmd),
            ("L_tet", new_tether),
            ("release", release),
            ("r_disc", r_disc),
        ):
            out[name].append(value)

        # kinematic USV update
        usv_v = speed_cmd * np.array([math.cos(heading_cmd), math.sin(heading_cmd)])
        usv_v = usv_v + sc.current
        usv_p = usv_p + dt * np.array([usv_v[0], usv_v[1], 0.0])
        tether, heading_prev, sep_prev = new_tether, heading_cmd, e_uh
    return {k: np.asarray(v) for k, v in out.items()}


# --------------------------------------------------------------------------------------
# Throughput table.


def machine_info() -> dict[str, Any]:
    """Device, JAX version, CPU count and the load average at the time of the call."""
    device = jax.devices()[0]
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "device": f"{device.platform}:{device.device_kind}",
        "jax_version": jax.__version__,
        "numpy_version": np.__version__,
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else None,
        "processor": platform.processor() or platform.machine(),
        # the package sets --xla_cpu_max_isa=AVX unless TTAVO_ALLOW_FMA=1 (__init__)
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "load_average": load,
    }


def _capacity_for(batch: int, capacity: int | None) -> int:
    return max(1, min(batch, DEFAULT_CAPACITY if capacity is None else capacity))


def run_benchmark(
    batches: Sequence[int] = DEFAULT_BATCHES,
    n_steps: int = DEFAULT_STEPS,
    capacity: int | None = None,
    dtype: Any = jnp.float32,
    repeats: int = 3,
    seed: int = DEFAULT_SEED,
    numpy_scenarios: int = NUMPY_SCENARIOS,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The benchmark record (``ttavo bench --json`` prints it)."""
    log = log or (lambda _: None)
    dtype_name = jnp.dtype(dtype).name
    results: list[dict[str, Any]] = []
    info = machine_info()
    log(f"machine: {info}")

    # NumPy reference; its closed loops give the planner-step states
    states, modes, reference = recorded_states(numpy_scenarios, n_steps, dtype, seed)
    log(
        f"numpy reference: {reference['steps_per_s']:.0f} scenario-steps/s "
        f"(grid fraction {reference['grid_fraction']:.2f}); {states.size} states"
    )

    # (a) one planner step on a batch of recorded closed-loop states
    pick_rng = np.random.default_rng(seed)
    for batch in batches:
        cap = _capacity_for(batch, capacity)
        index = pick_rng.choice(states.size, batch, replace=batch > states.size)
        sub = states.take(index)
        timing, out = time_compiled(
            planner_step,
            (sub.config,),
            (sub.params, sub.obs, sub.memory, sub.dt),
            dict(capacity=cap),
            repeats,
        )
        mode = np.asarray(out[2])
        if not np.array_equal(mode, modes.reshape(-1)[index]) and dtype_name == (
            "float64"
        ):
            log("warning: planner-step modes differ from the NumPy reference")
        results.append(
            dict(
                what="planner-step",
                batch=batch,
                dtype=dtype_name,
                capacity=cap,
                compile_s=timing.compile_s,
                steps_per_s=batch / timing.median_s,
                best_steps_per_s=batch / timing.best_s,
                cpu_per_wall=timing.cpu_per_wall,
                steps_per_cpu_s=batch / (timing.median_s * timing.cpu_per_wall),
                repeats=timing.repeats,
                grid_fraction=float(np.mean(mode != MODE_NOMINAL)),
            )
        )
        log(_format_record(results[-1]))

    # (b) the full rollout with metrics
    all_modes = rollout_modes(max(batches), n_steps, dtype, seed)
    for batch in batches:
        cap = _capacity_for(batch, capacity)
        config, params, scenario = encounter_batch(batch, dtype, seed)
        config = windowed(config, params)
        timing, (_, metrics) = time_compiled(
            _rollout_jit,
            (config,),
            (params, scenario),
            dict(n_steps=n_steps, model="kinematic", record=False, capacity=cap),
            repeats,
        )
        results.append(
            dict(
                what="rollout",
                batch=batch,
                dtype=dtype_name,
                capacity=cap,
                steps=n_steps,
                compile_s=timing.compile_s,
                steps_per_s=batch * n_steps / timing.median_s,
                best_steps_per_s=batch * n_steps / timing.best_s,
                cpu_per_wall=timing.cpu_per_wall,
                steps_per_cpu_s=batch
                * n_steps
                / (timing.median_s * timing.cpu_per_wall),
                repeats=timing.repeats,
                grid_fraction=float(np.mean(all_modes[:batch] != MODE_NOMINAL)),
                window_overflow_steps=int(np.sum(metrics.window_overflow_steps)),
            )
        )
        log(_format_record(results[-1]))

    for r in results:
        r["speedup_vs_numpy"] = r["steps_per_s"] / reference["steps_per_s"]
        r["cpu_speedup_vs_numpy"] = r["steps_per_cpu_s"] / reference["steps_per_cpu_s"]
    config = states.config
    return {
        "benchmark": "ttavo bench",
        "configuration": {
            "heading_samples": config.heading_samples,
            "speed_samples": config.speed_samples,
            "vessels": int(states.obs.obstacles.length.shape[-1]),
            "depth_layers": config.depth_layers,
            "boundary_samples": config.boundary_samples,
            "dt": float(states.dt[0]),
            "window_headings": config.window_headings,
            "steps": n_steps,
            "seed": seed,
        },
        **info,
        "load_average_end": machine_info()["load_average"],
        "dtype": dtype_name,
        "results": results,
        "numpy_reference_steps_per_s": reference["steps_per_s"],
        "numpy_reference": reference,
    }


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "capacity"))
def _rollout_modes(config, params, scenario, n_steps, capacity):
    """(B, K) modes of a rollout (XLA drops the rest of the recorded trajectory)."""
    traj, _ = rollout_batch(
        config, params, scenario, n_steps, record=True, capacity=capacity
    )
    return traj.mode


def rollout_modes(
    n: int,
    n_steps: int,
    dtype: Any,
    seed: int = DEFAULT_SEED,
    chunk: int = MODES_CHUNK,
) -> np.ndarray:
    """(n, K) modes of the first n :func:`encounter_batch` scenarios (JAX rollout).

    Runs in chunks of min(n, ``chunk``) scenarios (one compilation).
    """
    chunk = min(n, chunk)
    total = -(-n // chunk) * chunk
    config, params, scenario = encounter_batch(total, dtype, seed)
    config = windowed(config, params)
    parts = []
    for start in range(0, total, chunk):
        sl = slice(start, start + chunk)
        part = jax.tree.map(lambda x: x[sl], (params, scenario))  # noqa: B023
        parts.append(
            np.asarray(
                _rollout_modes(config, *part, n_steps, min(chunk, DEFAULT_CAPACITY))
            )
        )
    return np.concatenate(parts)[:n]


def _format_record(r: dict[str, Any]) -> str:
    speedup = r.get("speedup_vs_numpy")
    tail = f"  {speedup:7.1f}×" if speedup is not None else ""
    return (
        f"{r['what']:<13}{r['batch']:>6}  {r['dtype']:<8}{r['capacity']:>5}"
        f"{r['compile_s']:>10.2f}{r['steps_per_s']:>12,.0f}{r['best_steps_per_s']:>12,.0f}"
        f"{r['cpu_per_wall']:>6.2f}{r['steps_per_cpu_s']:>12,.0f}"
        f"{r['grid_fraction']:>6.2f}{tail}"
    )


def format_report(record: dict[str, Any]) -> str:
    """Human-readable table of a :func:`run_benchmark` record."""
    cfg = record["configuration"]
    lines = [
        "ttavo bench — closed-loop scenario-steps/s (paper configuration: "
        f"{cfg['heading_samples']}×{cfg['speed_samples']} grid, {cfg['vessels']} "
        f"vessels, N_z={cfg['depth_layers']}, N_θ={cfg['boundary_samples']}, "
        f"Δt={cfg['dt']:.3g} s, window {cfg['window_headings']} headings, "
        f"K={cfg['steps']} steps)",
        f"device {record['device']}, {record['cpu_count']} CPUs "
        f"(affinity {record['cpu_affinity']}), JAX {record['jax_version']}, "
        f"NumPy {record['numpy_version']}, dtype {record['dtype']}, "
        f"XLA_FLAGS={record['xla_flags'] or '(none)'!r}",
        f"load average (1, 5, 15 min) at start {_fmt_load(record['load_average'])}, "
        f"at end {_fmt_load(record['load_average_end'])}",
        "",
        f"{'what':<13}{'batch':>6}  {'dtype':<8}{'cap':>5}{'compile s':>10}"
        f"{'steps/s':>12}{'best':>12}{'CPU':>6}{'steps/CPU-s':>12}{'grid':>6}"
        "  vs NumPy",
    ]
    lines += [_format_record(r) for r in record["results"]]
    ref = record["numpy_reference"]
    lines += [
        "",
        f"NumPy reference (one scenario at a time, {ref['dtype']}, "
        f"{ref['scenarios']} scenarios × {ref['steps']} steps, grid fraction "
        f"{ref['grid_fraction']:.2f}): {ref['steps_per_s']:,.0f} scenario-steps/s, "
        f"{ref['steps_per_cpu_s']:,.0f} per CPU-second",
        "steps/s: scenario-steps per second, median of the timed calls (best: the "
        "fastest call); CPU: process CPU time / wall time during the timed calls "
        "(< 1: other processes took the cores; ≤ 2 on 2 cores); steps/CPU-s: per "
        "second of CPU time, what one busy core gets; grid: fraction of the "
        "scenario-steps whose v_nom was forbidden (candidate grid evaluated); cap: "
        "compaction slots; vs NumPy: steps/s ratio to the NumPy reference.",
    ]
    return "\n".join(lines)


def _fmt_load(load: Sequence[float] | None) -> str:
    return "n/a" if load is None else ", ".join(f"{x:.2f}" for x in load)


# --------------------------------------------------------------------------------------
# Per-part profile and flop count.

_ARITH = {
    "add", "sub", "mul", "max", "min", "neg", "abs", "sign", "floor", "ceil",
    "round", "select_n", "lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not",
    "xor", "nextafter", "is_finite", "copysign", "square", "shift_left",
    "shift_right_logical", "shift_right_arithmetic", "add_any",
}  # fmt: skip
_DIV = {"div", "rem"}
_SQRT = {"sqrt", "rsqrt", "cbrt"}
_TRANSCENDENTAL = {
    "exp", "exp2", "log", "log1p", "expm1", "sin", "cos", "tan", "atan2", "atan",
    "asin", "acos", "tanh", "logistic", "erf", "erfc", "erf_inv", "sinh", "cosh",
    "pow",
}  # fmt: skip
_REDUCE = {
    "reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "reduce_and",
    "reduce_or", "reduce_xor", "argmin", "argmax", "cumsum", "cummax", "cummin",
    "cumprod", "cumlogsumexp",
}  # fmt: skip
FLOP_CATEGORIES = ("arith", "div", "sqrt", "transcendental", "reduce", "threefry")


def _size(aval) -> int:
    return int(np.prod(getattr(aval, "shape", ()), dtype=np.int64))


def count_ops(jaxpr) -> dict[str, float]:
    """Elementwise operation counts of a (closed) jaxpr, loops multiplied out.

    Categories: ``arith`` (add, mul, compare, select, min/max, …; one per output
    element, x**n as its multiplications), ``div``, ``sqrt``, ``transcendental``
    (sin, cos, atan2, exp, log; one each), ``reduce`` (one per input element) and
    ``threefry`` (random-bit blocks). ``scan`` bodies count ``length`` times, ``cond``
    its most expensive branch; a ``while`` body (unknown trip count) counts once and
    is reported as ``while_loops``. Data movement (gather, slice, concatenate, …) is
    free.
    """
    counts = dict.fromkeys(FLOP_CATEGORIES, 0.0)
    counts["while_loops"] = 0.0
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)

    def add(other: dict[str, float], times: float = 1.0) -> None:
        for k, v in other.items():
            counts[k] += times * v

    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        out = sum(_size(v.aval) for v in eqn.outvars)
        if name in _ARITH:
            counts["arith"] += out
        elif name == "integer_pow":
            y = abs(int(eqn.params["y"]))
            counts["arith"] += out * max(1, y.bit_length() - 1 + bin(y).count("1") - 1)
        elif name == "clamp":
            counts["arith"] += 2 * out
        elif name in _DIV:
            counts["div"] += out
        elif name in _SQRT:
            counts["sqrt"] += out
        elif name in _TRANSCENDENTAL:
            counts["transcendental"] += out
        elif name in _REDUCE:
            counts["reduce"] += sum(_size(v.aval) for v in eqn.invars)
        elif name in ("threefry2x32", "random_bits"):
            counts["threefry"] += out
        elif name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            k = int(np.prod([eqn.invars[0].aval.shape[d] for d in lc], dtype=np.int64))
            counts["arith"] += 2 * out * k
        elif name == "scan":
            add(count_ops(eqn.params["jaxpr"]), eqn.params["length"])
        elif name == "while":
            add(count_ops(eqn.params["body_jaxpr"]))
            add(count_ops(eqn.params["cond_jaxpr"]))
            counts["while_loops"] += 1
        elif name == "cond":
            branches = [count_ops(b) for b in eqn.params["branches"]]
            add(max(branches, key=lambda c: sum(c[k] for k in FLOP_CATEGORIES)))
        else:
            for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
                sub = eqn.params.get(key)
                if sub is not None and hasattr(getattr(sub, "jaxpr", sub), "eqns"):
                    add(count_ops(sub))
                    break
    return counts


def _one(tree):
    return jax.tree.map(lambda x: x[0], tree)


def _xla_flops(fn: Callable, *args) -> float | None:
    try:
        cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    except Exception:  # noqa: BLE001 - cost analysis is optional
        return None
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    return None if not cost else float(cost.get("flops", float("nan")))


def _step_parts(config: Config, states: StateBatch, capacity: int):
    """Per-part functions of one simulator step and their batched inputs.

    Returns:
        (parts: name → (batched jitted fn, args), single: name → (fn, one-scenario
        args) for the flop count, info dict).
    """
    params, obs, memory, dt = states.params, states.obs, states.memory, states.dt
    scenario = states.scenario
    model = "kinematic"
    t = states.step.astype(dt.dtype) * dt
    usv = UsvState(
        obs.usv_position,
        obs.usv_velocity,
        states.usv_heading,
        jnp.sqrt(jnp.sum(obs.usv_velocity**2, -1)),  # surge (first-order model only)
    )
    pre = jax.jit(jax.vmap(functools.partial(prelude, config)))(params, obs, memory, dt)
    need = np.asarray(~pre.nominal_safe)
    n_need = int(need.sum())
    # a full compaction round: ``capacity`` states whose v_nom is forbidden
    need_idx = np.flatnonzero(need)
    if need_idx.size == 0:
        need_idx = np.zeros(1, np.int64)
    round_idx = need_idx[np.arange(capacity) % need_idx.size]
    pick = functools.partial(jax.tree.map, lambda x: x[round_idx])
    r_params, r_obs, r_memory, r_pre = pick(params), pick(obs), pick(memory), pick(pre)

    def window_velocities(params, pre, memory):
        from ttavo_jax.core.geometry import wrap
        from ttavo_jax.core.vo import candidate_headings

        headings = candidate_headings(config, params, pre.heading_nom)
        admissible = jnp.abs(wrap(headings - memory.heading_cmd)) <= (
            params.heading_step_max
        )
        width = min(config.window_headings or headings.shape[0], headings.shape[0])
        start = jnp.clip(jnp.argmax(admissible), 0, headings.shape[0] - width)
        window = jax.lax.dynamic_slice(headings, (start,), (width,))
        return candidate_velocities(window, candidate_speeds(config, params))

    r_vel = jax.jit(jax.vmap(window_velocities))(r_params, r_pre, r_memory)

    def observe_part(scenario, usv, t, k):
        return observe(scenario, usv, t, k)

    def envelope_part(params, obs, memory):
        return planner_radius(config, params, obs, memory.tether_length)

    def frames_part(obs):
        return obstacle_frames(obs.obstacles, obs.usv_position[:2])

    def nominal_vo_part(params, obs, pre):
        in_risk = risk_set(
            config, params, obs.obstacles, obs.usv_position[:2], pre.sd0, pre.r_disc
        )
        clear = velocity_clearance(
            config,
            params,
            obs.obstacles,
            pre.r0,
            pre.a,
            pre.b,
            pre.sd0,
            pre.r_disc,
            pre.v_nom,
        )
        return forbidden(config, clear, in_risk)

    def prelude_part(params, obs, memory, dt):
        return prelude(config, params, obs, memory, dt)

    def candidate_vo_part(params, obs, pre, velocities):
        clear = velocity_clearance(
            config,
            params,
            obs.obstacles,
            pre.r0,
            pre.a,
            pre.b,
            pre.sd0,
            pre.r_disc,
            velocities,
        )
        return forbidden(config, clear, pre.in_risk)

    def evade_part(params, obs, memory, pre):
        return evade(config, params, obs, memory, pre)

    ev = jax.jit(
        lambda: _compacted_evasion(config, params, obs, memory, pre, capacity)
    )()

    def finish_part(pre, ev_v, has_choice, memory):
        return finish(pre, ev_v, has_choice, memory)

    v_cmd, heading_cmd, speed_cmd, mode, _ = jax.jit(jax.vmap(finish_part))(
        pre, ev[0], ev[1], memory
    )
    n_slots = obs.obstacles.length.shape[-1]
    metrics0 = jax.tree.map(
        lambda x: jnp.broadcast_to(x, dt.shape + x.shape),
        RunMetrics.empty(n_slots, dt.dtype),
    )

    def metrics_part(metrics, obs, true_obstacles, params, pre, mode, dt):
        m = step_metrics(
            obs.usv_position[:2],
            true_obstacles,
            pre.r_disc,
            params.hull_radius,
            pre.tether_length,
            pre.distance_3d,
            pre.d_xy,
        )
        return metrics.update(m, pre.tether_length, pre.release, mode, dt)

    def vehicle_part(usv, speed_cmd, heading_cmd, scenario):
        return usv_step(model, usv, speed_cmd, heading_cmd, scenario)

    true_obstacles = obs.obstacles  # noise-free encounters: seen = true

    def whole_step(params, obs, memory, dt, scenario, usv, t, k, metrics):
        obs_b, true_b = jax.vmap(observe)(scenario, usv, t, k)
        pre = jax.vmap(functools.partial(prelude, config))(params, obs_b, memory, dt)
        ev_v, has_choice, _, overflow = _compacted_evasion(
            config, params, obs_b, memory, pre, capacity
        )
        v_cmd, heading_cmd, speed_cmd, mode, memory = jax.vmap(finish)(
            pre, ev_v, has_choice, memory
        )
        metrics = jax.vmap(metrics_part)(metrics, obs_b, true_b, params, pre, mode, dt)
        usv = jax.vmap(vehicle_part)(usv, speed_cmd, heading_cmd, scenario)
        return usv, memory, metrics

    def batched(fn):
        return jax.jit(jax.vmap(fn))

    k = states.step
    parts = {
        "observe": (batched(observe_part), (scenario, usv, t, k)),
        "prelude": (batched(prelude_part), (params, obs, memory, dt)),
        "prelude/envelope r_disc": (batched(envelope_part), (params, obs, memory)),
        "prelude/obstacle frames, sd0": (batched(frames_part), (obs,)),
        "prelude/v_nom VO": (batched(nominal_vo_part), (params, obs, pre)),
        "evade (compacted)": (
            jax.jit(
                lambda params, obs, memory, pre: _compacted_evasion(
                    config, params, obs, memory, pre, capacity
                )
            ),
            (params, obs, memory, pre),
        ),
        "evade/one round": (
            batched(evade_part),
            (r_params, r_obs, r_memory, r_pre),
        ),
        "evade/one round: candidate VO": (
            batched(candidate_vo_part),
            (r_params, r_obs, r_pre, r_vel),
        ),
        "finish": (batched(finish_part), (pre, ev[0], ev[1], memory)),
        "metrics": (
            batched(metrics_part),
            (metrics0, obs, true_obstacles, params, pre, mode, dt),
        ),
        "vehicle update": (
            batched(vehicle_part),
            (usv, speed_cmd, heading_cmd, scenario),
        ),
        "whole step (one jit)": (
            jax.jit(whole_step),
            (params, obs, memory, dt, scenario, usv, t, k, metrics0),
        ),
    }
    single = {
        "observe": (observe_part, _one((scenario, usv, t, k))),
        "prelude": (prelude_part, _one((params, obs, memory, dt))),
        "prelude/envelope r_disc": (envelope_part, _one((params, obs, memory))),
        "prelude/obstacle frames, sd0": (frames_part, _one((obs,))),
        "prelude/v_nom VO": (nominal_vo_part, _one((params, obs, pre))),
        "evade/one round": (evade_part, _one((r_params, r_obs, r_memory, r_pre))),
        "evade/one round: candidate VO": (
            candidate_vo_part,
            _one((r_params, r_obs, r_pre, r_vel)),
        ),
        "finish": (finish_part, _one((pre, ev[0], ev[1], memory))),
        "metrics": (
            metrics_part,
            _one((metrics0, obs, true_obstacles, params, pre, mode, dt)),
        ),
        "vehicle update": (vehicle_part, _one((usv, speed_cmd, heading_cmd, scenario))),
    }
    rounds = -(-n_need // capacity)
    info = dict(n_need=n_need, rounds=rounds, capacity=capacity)
    return parts, single, info


# Results per cycle and core for the roofline. XLA's CPU code uses 8-wide float32
# vectors by default (``--xla_cpu_prefer_vector_width=256``): add, mul, compare,
# select, min/max on 2 vector ports (2 × 8); vdivps ymm ≈ 8 lanes per 5 cycles,
# vsqrtps ymm per 6; sin/cos/atan2 ≈ 35 vector operations (XLA's polynomials);
# threefry ≈ 40 integer operations per block.
LANES_PER_CYCLE = {
    "arith": 16.0,
    "div": 8.0 / 5.0,
    "sqrt": 8.0 / 6.0,
    "transcendental": 16.0 / 35.0,
    "reduce": 16.0,
    "threefry": 16.0 / 40.0,
}


def _cpu_ghz() -> float:
    """Nominal clock (GHz): /proc/cpuinfo ``cpu MHz`` (BogoMIPS/2 as a fallback)."""
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return 2.5
    for key, scale in (("cpu MHz", 1e-3), ("bogomips", 0.5e-3)):
        for line in text.splitlines():
            if line.lower().startswith(key.lower()):
                try:
                    return float(line.split(":")[1]) * scale
                except ValueError:
                    break
    return 2.5


def run_profile(
    batch: int = PROFILE_BATCH,
    n_steps: int = DEFAULT_STEPS,
    capacity: int | None = None,
    dtype: Any = jnp.float32,
    seed: int = DEFAULT_SEED,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Time the parts of one simulator step at ``batch``; count their flops."""
    log = log or (lambda _: None)
    cap = _capacity_for(batch, capacity)
    states, _, _ = recorded_states(NUMPY_SCENARIOS, n_steps, dtype, seed)
    index = np.random.default_rng(seed).choice(
        states.size, batch, replace=batch > states.size
    )
    sub = states.take(index)
    parts, single, info = _step_parts(states.config, sub, cap)
    overhead, _, _ = time_function(jax.jit(lambda x: x + 1), (jnp.zeros(4, dtype),))
    # Interleaved rounds, so that every part sees the same background load.
    times: dict[str, list[tuple[float, float, float]]] = {name: [] for name in parts}
    for _ in range(PROFILE_ROUNDS):
        for name, (fn, args) in parts.items():
            times[name].append(time_function(fn, args))
    rows = []
    for name, t in times.items():
        median = statistics.median(x[0] for x in t)
        best = min(x[1] for x in t)
        rows.append(
            dict(
                part=name,
                us_per_step=median * 1e6,
                best_us_per_step=best * 1e6,
                ns_per_scenario=median * 1e9 / batch,
                cpu_per_wall=statistics.median(x[2] for x in t),
            )
        )
        log(f"{name:<34}{median * 1e6:>10.0f} µs (best {best * 1e6:.0f})")
    grid_fraction = info["n_need"] / batch
    ghz = _cpu_ghz()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1

    def bound_s(counts: dict[str, float], n_cores: int = 1) -> float:
        rate = ghz * 1e9 * n_cores
        return sum(counts[k] / (LANES_PER_CYCLE[k] * rate) for k in FLOP_CATEGORIES)

    timed = {r["part"]: r for r in rows}
    flops = {}
    for name, (fn, args) in single.items():
        counts = count_ops(jax.make_jaxpr(fn)(*args))
        counts["xla_flops"] = _xla_flops(fn, *args)
        per_call = cap if name.startswith("evade/") else batch
        counts["bound_ns_1core"] = bound_s(counts) * 1e9
        counts["best_ns"] = timed[name]["best_us_per_step"] * 1e3 / per_call
        flops[name] = counts
    per_step = dict.fromkeys(FLOP_CATEGORIES, 0.0)
    for name in ("observe", "prelude", "finish", "metrics", "vehicle update"):
        for k in FLOP_CATEGORIES:
            per_step[k] += flops[name][k]
    # evade runs on whole compaction rounds: rounds × capacity evaluations per step
    evaluations = info["rounds"] * cap / batch
    for k in FLOP_CATEGORIES:
        per_step[k] += evaluations * flops["evade/one round"][k]
    seconds_per_step = bound_s(per_step, cores)
    whole = timed["whole step (one jit)"]
    return {
        "batch": batch,
        "dtype": jnp.dtype(dtype).name,
        "capacity": cap,
        "grid_fraction": grid_fraction,
        "rounds": info["rounds"],
        "evade_evaluations_per_step": evaluations,
        "dispatch_overhead_us": overhead * 1e6,
        "parts": rows,
        "flops_per_call": flops,
        "flops_per_step": per_step,
        "roofline": {
            "ghz": ghz,
            "cores": cores,
            "lanes_per_cycle": LANES_PER_CYCLE,
            "bound_steps_per_s": 1.0 / seconds_per_step,
            "measured_steps_per_s": batch / (whole["us_per_step"] * 1e-6),
            "best_steps_per_s": batch / (whole["best_us_per_step"] * 1e-6),
        },
        **machine_info(),
    }


def format_profile(record: dict[str, Any]) -> str:
    """Human-readable profile and roofline of a :func:`run_profile` record."""
    b = record["batch"]
    lines = [
        f"ttavo bench --profile — one simulator step at batch {b} ({record['dtype']}, "
        f"capacity {record['capacity']}, grid fraction {record['grid_fraction']:.2f}: "
        f"{record['rounds']} compaction rounds)",
        f"device {record['device']}, {record['cpu_count']} CPUs, JAX "
        f"{record['jax_version']}, XLA_FLAGS={record['xla_flags'] or '(none)'!r}, load "
        f"average {_fmt_load(record['load_average'])}; a trivial jitted call costs "
        f"{record['dispatch_overhead_us']:.0f} µs",
        "",
        f"{'part':<34}{'µs/step':>10}{'best µs':>10}{'ns/scenario':>13}{'CPU':>6}",
    ]
    for r in record["parts"]:
        lines.append(
            f"{r['part']:<34}{r['us_per_step']:>10.0f}{r['best_us_per_step']:>10.0f}"
            f"{r['ns_per_scenario']:>13.0f}{r['cpu_per_wall']:>6.2f}"
        )
    lines += [
        "(each part jitted and vmapped on its own; median of the medians and best of "
        f"{PROFILE_ROUNDS} interleaved rounds of ≥ 5 calls; "
        "'evade/one round' is one vmapped evade over `capacity` scenarios — the "
        "compacted evade runs `rounds` of them and gathers/scatters around them)",
        "",
        "operations per call, one scenario (jaxpr count, loops multiplied out; XLA's "
        "cost analysis counts loop bodies once); compute bound on one core vs the "
        "best measured time per scenario:",
        f"{'part':<31}"
        + "".join(f"{k[:7]:>9}" for k in FLOP_CATEGORIES)
        + f"{'XLA':>9}{'bound ns':>10}{'best ns':>9}",
    ]
    for name, c in record["flops_per_call"].items():
        xla = c.get("xla_flops")
        lines.append(
            f"{name:<31}"
            + "".join(f"{c[k]:>9.0f}" for k in FLOP_CATEGORIES)
            + (f"{xla:>9.0f}" if xla is not None else f"{'n/a':>9}")
            + f"{c['bound_ns_1core']:>10.0f}{c['best_ns']:>9.0f}"
        )
    ps = record["flops_per_step"]
    roof = record["roofline"]
    lines += [
        f"{'per scenario-step':<31}"
        + "".join(f"{ps[k]:>9.0f}" for k in FLOP_CATEGORIES)
        + f"  (evade × {record['evade_evaluations_per_step']:.2f})",
        "",
        f"roofline: {roof['cores']} cores × {roof['ghz']:.2f} GHz; results/cycle/core "
        + ", ".join(f"{k} {v:.2f}" for k, v in roof["lanes_per_cycle"].items()),
        f"  compute bound {roof['bound_steps_per_s']:,.0f} scenario-steps/s; "
        f"measured whole step {roof['measured_steps_per_s']:,.0f} (median), "
        f"{roof['best_steps_per_s']:,.0f} (best) = "
        f"{100 * roof['best_steps_per_s'] / roof['bound_steps_per_s']:.0f}% of the "
        "bound",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Command line.


def _batches(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of integers: {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError("batch sizes must be positive integers")
    return values


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError("must be ≥ 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ttavo bench",
        description="Closed-loop throughput (scenario-steps/s) of the batch engine on "
        "the paper configuration, against a plain NumPy loop.",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--batches",
        type=_batches,
        default=list(DEFAULT_BATCHES),
        help="comma-separated batch sizes (default 1,64,1024,4096)",
    )
    parser.add_argument(
        "--steps",
        type=_positive,
        default=DEFAULT_STEPS,
        help=f"rollout steps K (default {DEFAULT_STEPS})",
    )
    parser.add_argument(
        "--capacity",
        type=_positive,
        default=None,
        help=f"compaction slots per round (default min(batch, {DEFAULT_CAPACITY}))",
    )
    parser.add_argument(
        "--repeats", type=_positive, default=3, help="timed repeats (≥ 3 recommended)"
    )
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    parser.add_argument(
        "--numpy-scenarios",
        type=_positive,
        default=NUMPY_SCENARIOS,
        help="scenarios timed with the NumPy reference",
    )
    parser.add_argument(
        "--profile",
        action="store_true",
        help="instead of the table: time the parts of one step and count flops",
    )
    parser.add_argument(
        "--profile-batch", type=_positive, default=PROFILE_BATCH, help="batch size"
    )
    parser.add_argument(
        "--save-json", metavar="PATH", default=None, help="also write the JSON here"
    )
    return parser


def cli_main(argv: Sequence[str]) -> int:
    """``ttavo bench [--json] [--batches 1,64] [--steps K] [--capacity C] …``."""
    args = build_parser().parse_args(list(argv))
    dtype = jnp.float32 if args.dtype == "float32" else jnp.float64

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    # float32 runs with x64 off: the kernels promote float32 inputs under x64.
    with jax.enable_x64(args.dtype == "float64"):
        if args.profile:
            record = run_profile(
                args.profile_batch, args.steps, args.capacity, dtype, args.seed, log
            )
            text = format_profile(record)
        else:
            record = run_benchmark(
                args.batches,
                args.steps,
                args.capacity,
                dtype,
                args.repeats,
                args.seed,
                args.numpy_scenarios,
                log,
            )
            text = format_report(record)
    payload = json.dumps(record, indent=2, default=_json_default)
    if args.save_json:
        with open(args.save_json, "w") as f:
            f.write(payload + "\n")
    print(payload if args.json else text)
    return 0


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic | np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


if __name__ == "__main__":
    sys.exit(cli_main(sys.argv[1:]))
