"""Certificates of avoidability (ttavo_jax.avoid), re-verified independently.

Hand-built encounters: trivially avoidable (with a current), avoidable only by stepping
aside, avoidable only with tether release, and the same with a first-order USV. Every
certificate is checked by ``certificate_check`` (float64 NumPy, no ttavo_jax code).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from certificate_check import check_certificate

from ttavo_jax.avoid.certificate import Maneuver
from ttavo_jax.avoid.classify import AVOIDABLE, certify
from ttavo_jax.config.scenario import parse_scenario
from ttavo_jax.studies.avoid.encounter import avoid_spec, reference_arrays

DURATION = 60.0


def encounter(beam=7.0, length=12.0, model="kinematic", current=(0.0, 0.0), **params):
    """A head-on vessel over the HROV's route, meeting it about 31 s in."""
    doc = {
        "scenario": {"duration": DURATION, "dt": 0.1, "current": list(current)},
        "usv": {"position": [0.0, 0.0, 0.0], "model": model},
        "hrov": {
            "position": [0.0, 0.0, -15.0],
            "route": [[0.0, 0.0], [400.0, 0.0]],
            "speed": 1.2,
        },
        "obstacle": [
            {
                "length": length,
                "beam": beam,
                "draft": 2.0,
                "speed": 0.75,
                "heading_deg": 180.0,
                "position": [60.0, 0.0, 0.0],
            }
        ],
        "params": dict(params),
    }
    return doc


def check_dict(doc, spec):
    resolved = spec.resolved_params()
    sc = {
        "dt": doc["scenario"]["dt"],
        "usv_position": doc["usv"]["position"],
        "hrov_position": doc["hrov"]["position"],
        "route": doc["hrov"]["route"],
        "hrov_speed": doc["hrov"]["speed"],
        "current": doc["scenario"]["current"],
        "model": doc["usv"]["model"],
        "obstacles": doc["obstacle"],
        "surge_time_constant": spec.surge_time_constant,
        "heading_time_constant": spec.heading_time_constant,
        "yaw_rate_max": spec.yaw_rate_max,
    }
    return sc, resolved


def classify_doc(doc):
    spec = parse_scenario(copy.deepcopy(doc), "test.toml")
    sim, result = avoid_spec(spec, prove=False)
    return spec, sim, result


def verified(doc):
    spec, sim, result = classify_doc(doc)
    assert result.cls == AVOIDABLE, result.proof
    arrays = reference_arrays(result, sim, spec)
    sc, params = check_dict(doc, spec)
    d_bd, m_tet = check_certificate(arrays, sc, params)
    assert d_bd == pytest.approx(result.d_bd_min, abs=1e-3)
    assert m_tet == pytest.approx(result.m_tet_min, abs=1e-6)
    return arrays, sim


@pytest.mark.slow
def test_trivially_avoidable_with_current():
    doc = encounter(current=(0.1, -0.05))
    doc["obstacle"][0]["position"] = [300.0, 250.0, 0.0]
    verified(doc)


def _offset_zero_unsafe(sim):
    never, no = np.asarray(1e9), np.asarray(0.0)
    zero = Maneuver(np.zeros(2), np.zeros(2), never, no, no, np.zeros(2), never)
    _, d_bd, m_tet = certify(
        sim.config, sim.params, sim.scenario, zero, sim.n_steps, sim.model
    )
    return d_bd <= 0 or m_tet <= 0


def test_avoidable_only_by_stepping_aside():
    arrays, sim = verified(encounter(release_rate=0.0))  # no release allowed
    assert _offset_zero_unsafe(sim)  # riding over the HROV is not safe
    lateral = np.abs(arrays["p_usv"][:, 1] - arrays["p_hrov"][:, 1])
    assert lateral.max() > 8.0
    assert arrays["L_tet"].max() <= 22.5 + 1e-9


@pytest.mark.slow
def test_avoidable_only_with_release():
    arrays, _ = verified(encounter(beam=14.0))
    assert arrays["L_tet"].max() > 22.5 + 0.5  # the tether had to be paid out
    _, _, result = classify_doc(encounter(beam=14.0, release_rate=0.0))
    assert result.cls != AVOIDABLE


@pytest.mark.slow
def test_first_order_certificate_obeys_the_lags():
    verified(encounter(model="first-order"))
