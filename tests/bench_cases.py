"""Closed-loop cases of the benchmark tests (tests/studies/test_bench.py,
test_numpy_baseline.py): small scenario batches and their JAX trajectories, float64."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import Config, Params
from ttavo_jax.sim.encounters import EncounterSpec, generate_batch
from ttavo_jax.sim.rollout import rollout_batch, windowed
from ttavo_jax.studies.bench.inputs import encounter_batch, paper_simulation


@dataclasses.dataclass(frozen=True)
class Case:
    """A batch of scenarios to run closed loop (float64, windowed config)."""

    name: str
    config: Config
    params: Params  # (B, …)
    scenario: object  # Scenario (B, …)
    n_steps: int


def _batched(tree, n):
    return jax.tree.map(
        lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + x.shape), tree
    )


def benchmark_and_paper(n_steps: int = 300) -> Case:
    """Encounter 0 of the benchmark and the literal paper scenario (30 s)."""
    with jax.enable_x64(True):
        config, params, scenario = encounter_batch(1, jnp.float64)
        paper = paper_simulation(jnp.float64)
        params, scenario = jax.tree.map(
            lambda x, y: jnp.concatenate([x, jnp.asarray(y)[None]]),
            (params, scenario),
            (paper.params, paper.scenario),
        )
        return Case(
            "benchmark+paper", windowed(config, params), params, scenario, n_steps
        )


def generated(n: int = 2, n_steps: int = 600, seed: int = 11, **params) -> Case:
    """Sweep-generator encounters with route turns, a current and inactive slots; the
    parameters are the defaults overridden by ``params``."""
    spec = EncounterSpec(route_turns=(1, 2), current_speed=(0.1, 0.3))
    with jax.enable_x64(True):
        scenario, _ = generate_batch(spec, seed, np.arange(n), n_steps * 0.1, 0.1)
        scenario = jax.tree.map(jnp.asarray, scenario)
        p = _batched(Params.create(jnp.float64, **params), n)
        return Case(f"generated{params}", windowed(Config(), p), p, scenario, n_steps)


def other_parameters(n_steps: int = 300) -> Case:
    """Benchmark encounters with a wider Δψ_max window, a coarser fan and w3 > 0."""
    with jax.enable_x64(True):
        config, params, scenario = encounter_batch(2, jnp.float64, seed=3)
        params = dataclasses.replace(
            params,
            heading_step_max=jnp.full(2, 0.3),
            heading_resolution_deg=jnp.full(2, 1.0),
            weight_speed=jnp.full(2, 1.0),
            recovery_rate=jnp.full(2, 0.5),
        )
        return Case(
            "other parameters", windowed(config, params), params, scenario, n_steps
        )


def jax_trajectory(case: Case):
    """The recorded JAX rollout of a case, as host arrays (B, K, …)."""
    with jax.enable_x64(True):
        traj, _ = rollout_batch(
            case.config, case.params, case.scenario, case.n_steps, record=True
        )
        return jax.tree.map(np.asarray, traj)
