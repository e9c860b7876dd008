"""Test configuration: float64, deterministic hypothesis, shared compiled kernels,
shared scenario builders.

Compiled kernels are shared across test files and xdist workers through JAX's
persistent compilation cache, in one temporary folder per test run (the controller
creates it and hands it to its workers, and removes it at the end): ``jax/`` for the
tests' own kernels, and ``cli/`` (``TTAVO_CACHE_DIR``, inherited by every ``ttavo``
subprocess) for the command's.

``jax_numpy_rank_promotion`` is deliberately left at its default ("allow"): with
"raise" the kernels fail, because several broadcast operands of different ranks
implicitly — ``geometry.to_body`` (scalar heading, batched vectors: (1,) with
(…, 1)), ``envelope.layer_depths`` ((N, 1) · (N_z,)), ``envelope.cross_section``
((…, 1) · (2,)), ``envelope.boundary_points``, ``envelope.disc_radius``,
``vo.obstacle_frames`` and ``vo.risk_set`` ((2,) − (N, 2)), ``tether.tether_excess``
((n_h, n_u, 2) − (2,)), and hence ``planner.plan_step``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fast_compile import xla_flags
from hypothesis import HealthCheck, settings

# The suite's XLA flags (tests/fast_compile.py), before JAX's backend starts.
os.environ["XLA_FLAGS"] = xla_flags(os.environ.get("XLA_FLAGS", ""))

jax.config.update("jax_enable_x64", True)

# The CLI's float32 determinism (docs/design.md): the package no longer sets it at
# import, so in-process results match the ``ttavo`` subprocesses bit for bit.
from ttavo_jax.runtime import deterministic_cpu  # noqa: E402

deterministic_cpu()

CACHE_ROOT_KEY = "ttavo_cache_root"  # in xdist's workerinput


def pytest_configure(config):
    """The run's compilation caches, before any test module is imported."""
    workerinput = getattr(config, "workerinput", None)
    if workerinput is not None:  # an xdist worker: the controller's folder
        root = Path(workerinput[CACHE_ROOT_KEY])
    else:
        root = Path(tempfile.mkdtemp(prefix="ttavo-test-cache-"))
        config.stash[_OWN_ROOT] = root
    config.stash[_ROOT] = root
    jax.config.update("jax_compilation_cache_dir", str(root / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    os.environ["TTAVO_CACHE_DIR"] = str(root / "cli")
    os.environ.pop("TTAVO_NO_CACHE", None)


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """xdist (controller): every worker uses this run's cache folder."""
    node.workerinput[CACHE_ROOT_KEY] = str(node.config.stash[_ROOT])


def pytest_unconfigure(config):
    root = config.stash.get(_OWN_ROOT, None)
    if root is not None:
        shutil.rmtree(root, ignore_errors=True)


_ROOT = pytest.StashKey[Path]()
_OWN_ROOT = pytest.StashKey[Path]()

settings.register_profile(
    "ci",
    deadline=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, fixed-seed generator per test (deterministic CI)."""
    return np.random.default_rng(20240613)


# ------------------------------------------------------------------ scenario builders
def make_obstacles(position, velocity, heading, length, beam, draft, active, dtype):
    """Obstacles from array-likes (N slots, or (B, N) for a batch)."""
    from ttavo_jax.core.types import Obstacles

    f = lambda x: jnp.asarray(np.asarray(x, float), dtype)  # noqa: E731
    return Obstacles(
        position=f(position),
        velocity=f(velocity),
        heading=f(heading),
        length=f(length),
        beam=f(beam),
        draft=f(draft),
        active=jnp.asarray(np.asarray(active, bool)),
    )


def make_state(state: dict, dtype=jnp.float64):
    """(Observation, PlannerMemory) from a dict of NumPy arrays (see random_states)."""
    from ttavo_jax.core.types import Observation, PlannerMemory

    f = lambda x: jnp.asarray(np.asarray(x, float), dtype)  # noqa: E731
    obstacles = make_obstacles(
        state["obs_position"],
        state["obs_velocity"],
        state["obs_heading"],
        state["obs_length"],
        state["obs_beam"],
        state["obs_draft"],
        state["obs_active"],
        dtype,
    )
    obs = Observation(
        usv_position=f(state["usv_position"]),
        usv_velocity=f(state["usv_velocity"]),
        hrov_position=f(state["hrov_position"]),
        hrov_velocity=f(state["hrov_velocity"]),
        route_direction=f(state["route_direction"]),
        obstacles=obstacles,
    )
    memory = PlannerMemory(
        tether_length=f(state["tether_length"]),
        heading_cmd=f(state["heading_cmd"]),
        separation_dir=f(state["separation_dir"]),
    )
    return obs, memory


def random_states(rng: np.random.Generator, n: int, n_obs: int = 3) -> dict:
    """A batch of n random planner states (leading axis n), NumPy float64.

    The USV sits near the origin, the HROV 0-20 m away horizontally and 5-25 m deep,
    obstacles 15-45 m away (biased towards the nominal heading so that many states are
    evasive), L_prev between 0.8·d_UH and 1.4·d_UH, ψ_cmd_prev near the LOS heading.
    """
    usv = np.zeros((n, 3))
    usv[:, :2] = rng.uniform(-5, 5, (n, 2))
    bearing = rng.uniform(-np.pi, np.pi, n)
    rad = rng.uniform(0, 20, n)
    rad[rng.random(n) < 0.05] = 0.0
    hrov = usv + np.stack(
        [rad * np.cos(bearing), rad * np.sin(bearing), -rng.uniform(5, 25, n)], -1
    )
    heading_nom = np.where(rad > 0, bearing, 0.0)
    route = np.stack([np.cos(heading_nom), np.sin(heading_nom)], -1)
    speed_usv = rng.uniform(0, 1.3, n)
    psi_usv = heading_nom + rng.uniform(-0.3, 0.3, n)
    d_uh = np.linalg.norm(hrov - usv, axis=1)
    obs_bearing = heading_nom[:, None] + rng.normal(0, 0.8, (n, n_obs))
    obs_dist = rng.uniform(15, 45, (n, n_obs))
    obs_pos = np.zeros((n, n_obs, 3))
    obs_pos[..., 0] = usv[:, None, 0] + obs_dist * np.cos(obs_bearing)
    obs_pos[..., 1] = usv[:, None, 1] + obs_dist * np.sin(obs_bearing)
    obs_heading = rng.uniform(-np.pi, np.pi, (n, n_obs))
    obs_speed = rng.uniform(0, 1.5, (n, n_obs))
    sep = rng.normal(size=(n, 2))
    return dict(
        usv_position=usv,
        usv_velocity=speed_usv[:, None]
        * np.stack([np.cos(psi_usv), np.sin(psi_usv)], -1),
        hrov_position=hrov,
        hrov_velocity=1.2 * route * (rng.random(n) < 0.8)[:, None],
        route_direction=route,
        obs_position=obs_pos,
        obs_velocity=obs_speed[..., None]
        * np.stack([np.cos(obs_heading), np.sin(obs_heading)], -1),
        obs_heading=obs_heading,
        obs_length=rng.uniform(2, 12, (n, n_obs)),
        obs_beam=rng.uniform(1, 5, (n, n_obs)),
        obs_draft=rng.uniform(0.5, 3, (n, n_obs)),
        obs_active=rng.random((n, n_obs)) < 0.85,
        tether_length=d_uh * rng.uniform(0.8, 1.4, n),
        heading_cmd=heading_nom + rng.uniform(-0.12, 0.12, n),
        separation_dir=sep / np.linalg.norm(sep, axis=1, keepdims=True),
    )


def take(state: dict, i) -> dict:
    """State i (or a sub-batch) of a batch from random_states."""
    return {k: v[i] for k, v in state.items()}


@pytest.fixture(scope="session")
def scenario():
    """Namespace of the scenario builders above."""

    class _S:
        make_obstacles = staticmethod(make_obstacles)
        make_state = staticmethod(make_state)
        random_states = staticmethod(random_states)
        take = staticmethod(take)

    return _S


# The slowest test files first, so that the two xdist workers (one file each at a
# time, pyproject addopts) do not end on a long tail of one heavy file. By their
# test-seconds in a full run (2026-12-25), heaviest first; xdist keeps this order
# (``--no-loadscope-reorder``; by default it sorts the files by their number of tests).
HEAVY_FIRST = (
    "test_interrupt.py",
    "test_notebooks.py",
    "test_contract.py",
    "test_sweep.py",
    "test_certificate.py",
    "test_sharding.py",
    "test_proof.py",
    "test_rh_search.py",
    "test_sweep_avoid.py",
    "test_bench.py",
    "test_tta_vo_planner.py",
    "test_regression.py",
    "test_tutorial.py",
    "test_tuning.py",
    "test_paper.py",
    "test_classify.py",
    "test_cache.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
