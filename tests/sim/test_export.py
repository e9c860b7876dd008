"""Export of generated encounters: scenario file → parse → build is bit-exact."""

from __future__ import annotations

import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax.config.scenario import dumps_scenario, parse_scenario
from ttavo_jax.sim.build import build
from ttavo_jax.sim.encounters import EncounterSpec, generate_batch
from ttavo_jax.sim.export import scenario_spec, take

DURATION, DT = 120.0, 0.1


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_export_rebuilds_bit_identical_arrays(dtype):
    """scenario_spec → TOML text → parse → build gives the generated arrays exactly."""
    spec = EncounterSpec(
        route_turns=(0, 2),
        current_speed=(0.0, 0.4),
        noise_position_std=(0.0, 0.5),
        noise_velocity_std=(0.0, 0.1),
    )
    scen, info = generate_batch(spec, 21, np.arange(40), DURATION, DT, dtype)
    for j in range(40):
        s, i = take(scen, j), take(info, j)
        text = dumps_scenario(scenario_spec(s, i, DURATION, model="first-order"))
        back = parse_scenario(tomllib.loads(text))
        sim = build(back, spec.slots, spec.waypoint_slots, dtype)
        got = jax.tree.leaves(jax.device_get(sim.scenario))
        for a, b in zip(got, jax.tree.leaves(s), strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
        assert sim.n_obstacles == int(i.n_vessels) and sim.model == "first-order"
