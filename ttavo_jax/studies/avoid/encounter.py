"""The avoidability workflow of one scenario file: classify, reference file, figure.

docs/avoidability.md. ``avoid_spec`` builds the scenario, classifies it
(``avoid.classify``) and returns the classification with the trajectory-file arrays of
its reference trajectory (docs/files.md: the same format as ``ttavo simulate``'s, with
the reference's own fields).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import jax
import numpy as np

from ttavo_jax.avoid.classify import Classification, classify
from ttavo_jax.core.geometry import unit
from ttavo_jax.core.vehicles import obstacles_at


def obstacle_tracks(scenario: Any, t: np.ndarray) -> dict[str, np.ndarray]:
    """True obstacle states at the times ``t`` (K,): p_obs (K, N, 3), v_obs, psi_obs."""
    with jax.enable_x64(True):
        obs = jax.vmap(lambda tk: obstacles_at(scenario.obstacles, tk))(np.asarray(t))
        n = np.asarray(scenario.obstacles.velocity).shape[0]
        k = len(t)
        return {
            "p_obs": np.asarray(obs.position),
            "v_obs": np.broadcast_to(
                np.asarray(scenario.obstacles.velocity), (k, n, 2)
            ),
            "psi_obs": np.broadcast_to(np.asarray(scenario.obstacles.heading), (k, n)),
        }


def reference_arrays(
    result: Classification, sim: Any, spec: Any
) -> dict[str, np.ndarray]:
    """Trajectory-file arrays of the reference trajectory (docs/files.md)."""
    from ttavo_jax.io.trajectory import trajectory_arrays

    ref = dict(result.reference)
    ref["v_cmd"] = ref["speed_cmd"][:, None] * np.asarray(unit(ref["psi_cmd"]))
    ref.update(obstacle_tracks(sim.scenario, ref["t"]))
    fields = sorted(ref)
    Reference = dataclasses.make_dataclass("Reference", fields, frozen=True)
    arrays = trajectory_arrays(Reference(**ref), sim, spec, summary_record(result))
    from ttavo_jax.runtime import provenance

    record = json.loads(str(arrays["params"]))
    record["reference"] = "avoidability certificate search (docs/avoidability.md)"
    record["dtype"] = "float64"  # the reference is flown and scored in float64
    record["provenance"] = provenance()
    arrays["params"] = np.asarray(json.dumps(record))
    return arrays


def summary_record(result: Classification) -> dict[str, Any]:
    """The JSON object of ``ttavo avoid --json`` (docs/avoidability.md)."""
    return {
        "class": result.cls,
        "d_bd_min": result.d_bd_min,
        "m_tet_min": result.m_tet_min,
        "proof": result.proof,
        "seconds": result.seconds,
    }


def avoid_spec(spec: Any, x64: bool = False, prove: bool = True):
    """Classify one scenario: ``(sim, classification)``.

    The search runs in float32 (``x64``: float64); certificates are always verified
    in float64.
    """
    from ttavo_jax.sim.build import build

    with jax.enable_x64(bool(x64)):
        sim = build(spec)
        result = classify(
            sim.config, sim.params, sim.scenario, sim.n_steps, sim.model, prove=prove
        )
    return sim, result
