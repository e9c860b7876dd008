"""Certificates of avoidability (ttavo_jax.avoid), re-verified independently.

Hand-built encounters: trivially avoidable (with a current), avoidable only by stepping
aside, avoidable only with tether release, the same with a first-order USV, and one
that only the taut stage certifies. Every certificate is checked by
``certificate_check`` (float64 NumPy, no ttavo_jax code).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from certificate_check import check_certificate

from ttavo_jax.avoid.certificate import TAUT_SLACK, TETHER_SLACK, Maneuver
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
    return arrays, sim, result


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
    arrays, sim, _ = verified(encounter(release_rate=0.0))  # no release allowed
    assert _offset_zero_unsafe(sim)  # riding over the HROV is not safe
    lateral = np.abs(arrays["p_usv"][:, 1] - arrays["p_hrov"][:, 1])
    assert lateral.max() > 8.0
    assert arrays["L_tet"].max() <= 22.5 + 1e-9


@pytest.mark.slow
def test_avoidable_only_with_release():
    arrays, _, _ = verified(encounter(beam=14.0))
    assert arrays["L_tet"].max() > 22.5 + 0.5  # the tether had to be paid out
    _, _, result = classify_doc(encounter(beam=14.0, release_rate=0.0))
    assert result.cls != AVOIDABLE


@pytest.mark.slow
def test_first_order_certificate_obeys_the_lags():
    verified(encounter(model="first-order"))


@pytest.mark.slow
def test_taut_stage_certifies_what_the_slack_tether_cannot():
    """A 28 m beam: with the 0.3 m tether slack no maneuver is safe (r_tether too
    large while the vessel passes); the taut stage's 0.03 m slack is."""
    doc = encounter(beam=28.0)
    # Stages 4-6 (the taut stage) run only where stages 1-3 (0.3 m slack) found no
    # certificate, so a stage >= 4 is that search's failure as well.
    _, _, result = verified(doc)
    assert result.proof["search_stage"] >= 4
    assert result.proof["maneuver"]["tether_slack_m"] == TAUT_SLACK
    assert result.m_tet_min < TETHER_SLACK / 2


def test_three_phase_maneuver_tracks_its_third_offset():
    """offset_a until switch_time, offset_b until switch_b, then offset_c (a resting
    HROV); a taut maneuver pays out the tether to d_UH + TAUT_SLACK."""
    doc = encounter()
    doc["hrov"]["speed"] = 0.0
    sim, _ = avoid_spec(parse_scenario(doc, "test.toml"), prove=False)
    m = Maneuver(
        np.array([0.0, 6.0]), np.array([0.0, -6.0]), np.asarray(12.0),
        np.asarray(0.0), np.asarray(1.0), np.array([0.0, 25.0]), np.asarray(30.0),
    )  # fmt: skip
    ref, _, _ = certify(sim.config, sim.params, sim.scenario, m, sim.n_steps, sim.model)
    lateral = ref["p_usv"][:, 1] - ref["p_hrov"][:, 1]
    for when, want in ((11.5, 6.0), (29.5, -6.0), (59.9, 25.0)):
        k = int(np.argmin(np.abs(ref["t"] - when)))
        assert abs(lateral[k] - want) < 0.5, (when, lateral[k])
    slack = ref["L_tet"] - np.linalg.norm(ref["p_hrov"] - ref["p_usv"], axis=-1)
    assert slack.min() > 0 and slack[-1] == pytest.approx(TAUT_SLACK, abs=1e-6)
