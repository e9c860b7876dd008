"""The benchmark's workload: fixed paper-like encounters and recorded planner states.

* :func:`encounter_batch` — the paper's encounter with the three vessels moved so that
  they meet the USV within the first ~60 s (about 60 % of the steps need the candidate
  grid), the same n scenarios for a seed at any n;
* :func:`planner_inputs` — the planner's inputs at every step of a recorded trajectory
  (the regression test replays them through the full-grid ``plan_step``);
* :func:`recorded_states` — closed-loop planner states of those encounters, from the
  NumPy baseline (:mod:`~ttavo_jax.studies.bench.numpy_baseline`, timed on the way),
  for the benchmark's planner-step timing and the profile.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import (
    MODE_NOMINAL,
    Config,
    Observation,
    Obstacles,
    Params,
    PlannerMemory,
    Scenario,
)
from ttavo_jax.core.vehicles import first_route_direction
from ttavo_jax.sim.rollout import windowed
from ttavo_jax.studies.bench.defaults import DEFAULT_SEED
from ttavo_jax.studies.bench.numpy_baseline import numpy_rollout


# Closest-approach times (s) of the three paper vessels to the USV's straight path
# (x = 1.2 t), drawn per scenario: vessel 1 (head-on) enters the 30 m risk set at
# 5-20 s, vessel 2 (crossing) and vessel 3 (overtaken) follow.
CPA_TIME_RANGES = ((20.0, 35.0), (25.0, 45.0), (35.0, 60.0))
MISS_DISTANCE = 4.0  # m, |lateral offset| at closest approach, uniform in ±
HEADING_JITTER_DEG = 10.0  # uniform in ±
SPEED_JITTER = (0.8, 1.2)  # factor on each vessel's paper speed
USV_NOMINAL_SPEED = 1.2  # m/s, the USV's speed when tracking the HROV (u0)


def paper_simulation(dtype: Any):
    """The paper scenario (docs/method.md §4) built with three obstacle slots."""
    from ttavo_jax.config.scenario import paper_scenario
    from ttavo_jax.sim.build import build

    return build(paper_scenario(), max_obstacles=3, dtype=dtype)


def _encounter_draws(n: int, n_obs: int, seed: int) -> tuple[np.ndarray, ...]:
    """(n, n_obs) CPA times, heading jitters (deg), speed factors, miss distances."""
    draws = []
    for i in range(n):  # one generator per scenario: scenario i independent of n
        rng = np.random.default_rng([seed, i])
        cpa = np.array([rng.uniform(lo, hi) for lo, hi in CPA_TIME_RANGES])
        jitter = rng.uniform(-HEADING_JITTER_DEG, HEADING_JITTER_DEG, n_obs)
        factor = rng.uniform(*SPEED_JITTER, n_obs)
        miss = rng.uniform(-MISS_DISTANCE, MISS_DISTANCE, n_obs)
        draws.append((cpa, jitter, factor, miss))
    return tuple(np.stack(x) for x in zip(*draws, strict=True))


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
    cpa, jitter, factor, miss = _encounter_draws(n, speed0.shape[0], seed)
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


def _separation_memory(traj: Any, route0: np.ndarray) -> np.ndarray:
    """(B, K, 2) e_UH memory: the last valid USV−HROV direction before each step."""
    p_usv, p_hrov = np.asarray(traj.p_usv), np.asarray(traj.p_hrov)
    n, k_steps = p_usv.shape[:2]
    delta = p_usv[..., :2] - p_hrov[..., :2]
    d_xy = np.sqrt(np.sum(delta * delta, -1))
    sep = np.empty((n, k_steps, 2), p_usv.dtype)
    last = -route0
    for k in range(k_steps):
        sep[:, k] = last  # the direction the planner used at step k − 1
        ok = d_xy[:, k] > 0
        unit = delta[:, k] / np.where(ok, d_xy[:, k], 1.0)[:, None]
        last = np.where(ok[:, None], unit, last)
    return sep


def planner_inputs(
    traj: Any, scenario: Scenario, params: Params
) -> tuple[Observation, PlannerMemory]:
    """The planner's inputs at every recorded step (B, K, …), from the trajectory alone.

    Observation: the recorded USV/HROV state, route direction and the obstacles as the
    planner saw them (sizes and ``active`` from ``scenario``). Memory (docs/files.md,
    index rule): L_prev = L_tet[k−1] (L0 at k = 0), ψ_cmd_prev = psi_cmd[k−1] (the
    route direction at k = 0), e_UH = the last valid USV−HROV direction before step k
    (−route direction initially, docs/method.md §3).

    Args:
        traj: a recorded trajectory (``rollout.Trajectory`` or the NumPy baseline's
            arrays as attributes), (B, K, …).
        scenario, params: the batch it was run with, (B, …).
    """
    dtype = np.asarray(traj.p_usv).dtype
    n, k_steps = np.asarray(traj.p_usv).shape[:2]
    route0 = np.asarray(jax.vmap(first_route_direction)(scenario)).astype(dtype)
    heading0 = np.asarray(jnp.arctan2(route0[:, 1], route0[:, 0]))  # as the planner

    def shift(x, first):
        x = np.asarray(x)
        first = np.broadcast_to(np.asarray(first, x.dtype)[..., None], (n, 1))
        return jnp.asarray(np.concatenate([first, x[:, :-1]], axis=1))

    memory = PlannerMemory(
        tether_length=shift(traj.L_tet, params.tether_length_nominal),
        heading_cmd=shift(traj.psi_cmd, heading0),
        separation_dir=jnp.asarray(_separation_memory(traj, route0)),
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
        """The states at ``index`` (S',) as a new batch."""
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


def _timed_baseline(config, params, scenario, n_steps):
    """Run and time the NumPy baseline on every scenario of the batch.

    Returns:
        (the trajectories as attributes (B, K, …), the baseline's timing record).
    """
    n = int(np.asarray(scenario.dt).shape[0])
    params_np = jax.tree.map(np.asarray, params)
    scenario_np = jax.tree.map(np.asarray, scenario)
    t0, cpu0 = time.perf_counter(), time.process_time()
    runs = [numpy_rollout(config, params_np, scenario_np, n_steps, i) for i in range(n)]
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    traj = SimpleNamespace(**{k: np.stack([r[k] for r in runs]) for k in runs[0]})
    reference = {
        "steps_per_s": n * n_steps / elapsed,
        "cpu_per_wall": cpu / elapsed,
        "steps_per_cpu_s": n * n_steps / cpu,
        "scenarios": n,
        "steps": n_steps,
        "dtype": "float64",
        "grid_fraction": float(np.mean(traj.mode != MODE_NOMINAL)),
    }
    return traj, reference


def recorded_states(
    n_scenarios: int, n_steps: int, dtype: Any, seed: int = DEFAULT_SEED
) -> tuple[StateBatch, np.ndarray, dict[str, Any]]:
    """Closed-loop planner states of ``n_scenarios`` encounters × ``n_steps`` steps.

    The closed loops run in the NumPy baseline (float64; the same decisions as the JAX
    rollout), which is timed on the way.

    Returns:
        (the states in ``dtype``, flattened to S = n_scenarios·n_steps; the modes
        (n_scenarios, n_steps); the NumPy baseline's timing record).
    """
    config, params, scenario = encounter_batch(
        n_scenarios, jnp.result_type(float), seed
    )
    config = windowed(config, params)
    traj, reference = _timed_baseline(config, params, scenario, n_steps)
    np_dtype = np.dtype(jnp.dtype(dtype).name)

    def cast(x):
        x = np.asarray(x)
        return x.astype(np_dtype) if x.dtype.kind == "f" else x

    params, scenario = jax.tree.map(lambda x: jnp.asarray(cast(x)), (params, scenario))
    traj = SimpleNamespace(**{k: cast(v) for k, v in vars(traj).items()})
    obs, memory = planner_inputs(traj, scenario, params)

    def flat(x):
        x = np.asarray(x)
        return jnp.asarray(x.reshape((-1,) + x.shape[2:]))

    def per_step(x):
        x = np.asarray(x)
        return flat(np.broadcast_to(x[:, None], (n_scenarios, n_steps) + x.shape[1:]))

    steps = np.broadcast_to(np.arange(n_steps, dtype=np.int32), traj.mode.shape)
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
    return states, traj.mode, reference
