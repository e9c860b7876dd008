"""sim/build.py: a ScenarioSpec → the traced Scenario, Params and static Config."""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.config.scenario import parse_scenario
from ttavo_jax.sim.build import build, noise_key_data
from ttavo_jax.sim.spec import ObstacleSpec

BASE = {
    "scenario": {"duration": 30.0, "dt": 0.1},
    "usv": {"position": [0.0, 0.0, 0.0]},
    "hrov": {"position": [0.0, 0.0, -15.0], "route": [[0.0, 0.0], [100.0, 0.0]],
             "speed": 1.2},
    "obstacle": [
        {"length": 6.0, "beam": 3.0, "draft": 1.5, "speed": 0.6, "heading_deg": 180.0,
         "position": [40.0, 0.0, 0.0]}
    ],
}  # fmt: skip


def mutate(**top) -> dict:
    """BASE with top-level tables replaced or HROV keys edited (``hrov__route``)."""
    data = copy.deepcopy(BASE)
    for key, value in top.items():
        if key.startswith("hrov__"):
            data["hrov"][key[len("hrov__") :]] = value
        else:
            data[key] = value
    return data


@pytest.fixture(scope="module", autouse=True)
def float64():
    with jax.enable_x64(True):
        yield


def test_build_pads_obstacles_and_route():
    data = mutate(
        hrov__route=[[0.0, 0.0], [30.0, 0.0], [30.0, 50.0]],
        params={"horizon": 6.0, "depth_layers": 4, "emergency": "max-clearance"},
        planner="basic-vo",
    )
    data["obstacle"].append(dict(data["obstacle"][0], position=[10.0, 20.0, 0.0]))
    sim = build(parse_scenario(data), max_obstacles=5, max_waypoints=6)
    obs = sim.scenario.obstacles
    np.testing.assert_array_equal(obs.active, [True, True, False, False, False])
    assert obs.position.shape == (5, 3)
    np.testing.assert_allclose(obs.velocity[0], [-0.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(obs.heading[0], math.pi)
    np.testing.assert_allclose(sim.scenario.route[3:], [[30.0, 50.0]] * 3)
    assert int(sim.scenario.route_count) == 3
    assert sim.n_obstacles == 2 and sim.n_steps == 300 and sim.model == "kinematic"
    assert sim.config.planner == "basic-vo"
    assert sim.config.depth_layers == 4 and sim.config.emergency == "max-clearance"
    assert float(sim.params.horizon) == 6.0
    assert float(sim.params.release_threshold) == 0.9  # default kept
    assert sim.params.horizon.dtype == jnp.float64  # the tests run under x64
    # one waypoint: the HROV stays put, the route is padded to two slots
    one = build(parse_scenario(mutate(hrov__route=[[0.0, 0.0]], hrov__speed=0.0)))
    assert one.scenario.route.shape == (2, 2)


def test_noise_seed_is_a_jax_key():
    for seed in (0, 7, 2**32 - 1):
        expected = jax.random.key_data(jax.random.PRNGKey(seed))
        np.testing.assert_array_equal(noise_key_data(seed), expected)
    np.testing.assert_array_equal(noise_key_data((3, 9)), [3, 9])


def test_slot_limits_are_value_errors():
    spec = parse_scenario(mutate())
    many = spec.replace(obstacles=spec.obstacles * 3)
    with pytest.raises(ValueError, match="3 obstacles exceed the slot limit of 2"):
        build(many, max_obstacles=2)
    with pytest.raises(ValueError, match="2 waypoints exceed the limit 1"):
        build(spec, max_waypoints=1)
    assert isinstance(spec.obstacles[0], ObstacleSpec)
