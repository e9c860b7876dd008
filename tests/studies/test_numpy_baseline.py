"""The NumPy speed baseline takes the JAX kernels' closed-loop decisions and follows
their trajectory (float64), and refuses what it does not implement."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from bench_cases import (
    benchmark_and_paper,
    generated,
    jax_trajectory,
    other_parameters,
)
from conftest import make_state, random_states

from ttavo_jax.core.guidance import los_nominal
from ttavo_jax.core.types import (
    MODE_EMERGENCY,
    MODE_EVASIVE,
    MODE_NOMINAL,
    Config,
    Params,
)
from ttavo_jax.planners.tta_vo.planner import plan_step, window_size
from ttavo_jax.planners.tta_vo.vo import candidate_headings
from ttavo_jax.studies.bench import numpy_baseline
from ttavo_jax.studies.bench.numpy_baseline import TRAJECTORY_NAMES, numpy_rollout

EXACT = ("mode", "release")
# the end-point distance of the VO and atan2 differ by round-off between NumPy and XLA
TOLERANCE = dict(v_cmd=1e-5, psi_cmd=1e-5, r_disc=1e-6)


def host(case):
    """(params, scenario) of a case as NumPy arrays."""
    return jax.tree.map(np.asarray, (case.params, case.scenario))


def assert_same_closed_loop(case):
    traj = jax_trajectory(case)
    params, scenario = host(case)
    for i in range(scenario.dt.shape[0]):
        ref = numpy_rollout(case.config, params, scenario, case.n_steps, i)
        assert set(ref) == set(TRAJECTORY_NAMES)
        for name in TRAJECTORY_NAMES:
            got, want = ref[name], getattr(traj, name)[i]
            assert got.shape == want.shape, name
            if name in EXACT:
                np.testing.assert_array_equal(got, want, err_msg=f"{case.name} {i}")
            else:
                np.testing.assert_allclose(
                    got, want, rtol=0, atol=TOLERANCE.get(name, 1e-6),
                    err_msg=f"{case.name} {i} {name}",
                )  # fmt: skip
    return traj


def test_same_decisions_on_the_benchmark_and_paper_scenarios():
    traj = assert_same_closed_loop(benchmark_and_paper())
    # the benchmark encounter exercises all three modes within the 300 steps
    for mode in (MODE_NOMINAL, MODE_EVASIVE, MODE_EMERGENCY):
        assert np.any(traj.mode[0] == mode)
    assert np.any(traj.release)


@pytest.mark.slow
@pytest.mark.slow
@pytest.mark.parametrize(
    "make",
    [generated, other_parameters],
    ids=["turns-current-inactive-slots", "other-parameters"],
)
def test_same_decisions_on_more_scenarios(make):
    case = make()
    traj = assert_same_closed_loop(case)
    assert np.any(traj.mode == MODE_EVASIVE) or np.any(traj.mode == MODE_EMERGENCY)


def test_heading_window_is_the_kernels(rng):
    """np_heading_window starts where plan_step's window does, on random states."""
    n, width = 64, 24
    state = random_states(rng, n)
    with jax.enable_x64(True):
        params = Params.create(jnp.float64)
        config = Config(window_headings=width)
        for i in range(n):
            one = {k: v[i] for k, v in state.items()}
            obs, memory = make_state(one)
            out, _ = plan_step(config, params, obs, memory, 0.1)
            _, heading_nom, _ = los_nominal(
                obs.usv_position, obs.hrov_position, obs.route_direction, params
            )
            headings = np.asarray(candidate_headings(config, params, heading_nom))
            start, window, admissible = numpy_baseline.np_heading_window(
                headings, float(memory.heading_cmd), 0.1, width
            )
            np.testing.assert_array_equal(
                np.asarray(out.heading_index), start + np.arange(width)
            )
            assert window.shape == admissible.shape == (width,)
    assert window_size(params) <= width


def test_refuses_what_it_does_not_implement():
    case = benchmark_and_paper(n_steps=2)
    params, scenario = host(case)
    for config in (
        case.config.replace(emergency="max-clearance"),
        case.config.replace(heading_side="both"),
        case.config.replace(planner="basic-vo"),
    ):
        with pytest.raises(ValueError, match="default Config"):
            numpy_rollout(config, params, scenario, 2)
    with pytest.raises(ValueError, match="kinematic"):
        numpy_baseline.check_supported(case.config, "first-order")
    noisy = dataclasses.replace(
        scenario, obstacle_noise=np.full_like(scenario.obstacle_noise, 0.1)
    )
    with pytest.raises(ValueError, match="noise-free"):
        numpy_rollout(case.config, params, noisy, 2)
