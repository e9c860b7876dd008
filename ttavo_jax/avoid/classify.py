"""Classify one encounter: avoidable (certificate), unavoidable (proof) or undecided.

docs/avoidability.md. The certificate search runs in the scenario's precision; the
certificate it returns is flown again and scored in float64 with the metrics code, and
only a float64-safe trajectory makes the encounter avoidable. Where no certificate is
found, the proof of unavoidability (``avoid.proof``) is tried; "undecided" is the
honest answer where neither succeeds.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.avoid.certificate import Maneuver, verify
from ttavo_jax.avoid.classes import (  # noqa: F401 (re-exported)
    AVOIDABLE,
    CLASSES,
    UNAVOIDABLE,
    UNDECIDED,
)
from ttavo_jax.avoid.search import DEFAULT_SETTINGS, SearchSettings


@dataclasses.dataclass(frozen=True)
class Classification:
    """One encounter's class and its evidence.

    Attributes:
        cls: ``"avoidable"`` | ``"unavoidable"`` | ``"undecided"``.
        d_bd_min, m_tet_min: m, margins of the reference trajectory (the certificate,
            or the best maneuver found where there is none; NaN if none was flown).
        reference: dict of (K, …) float64 arrays of the reference trajectory
            (``t p_usv v_usv p_hrov v_hrov speed_cmd psi_cmd L_tet r_tether d_bd
            m_tet``), or None.
        maneuver: the maneuver's parameters (JSON-able), or None.
        proof: JSON-able record of the argument (certificate or proof).
        seconds: s, wall time of the classification.
    """

    cls: str
    d_bd_min: float
    m_tet_min: float
    reference: dict[str, np.ndarray] | None
    maneuver: dict[str, Any] | None
    proof: dict[str, Any]
    seconds: float


def _to64(tree):
    return jax.tree.map(
        lambda x: (
            jnp.asarray(x, jnp.float64)
            if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
            else jnp.asarray(x)
        ),
        tree,
    )


def certify(config, params, scenario, maneuver: Maneuver, n_steps: int, model: str):
    """Fly ``maneuver`` in float64 and score every step: (reference dict, d_bd, m_tet)."""
    with jax.enable_x64(True):
        ref, d_bd, m_tet, r = verify(
            config, _to64(params), _to64(scenario), _to64(maneuver), n_steps, model
        )
        out = {k: np.asarray(v) for k, v in dataclasses.asdict(ref).items()}
        out.update(
            d_bd=np.asarray(d_bd), m_tet=np.asarray(m_tet), r_tether=np.asarray(r)
        )
    active = np.asarray(scenario.obstacles.active)
    d_min = float(np.min(out["d_bd"][:, active])) if active.any() else float("inf")
    return out, d_min, float(np.min(out["m_tet"]))


def maneuver_record(m: Maneuver) -> dict[str, Any]:
    """JSON-able maneuver parameters."""
    return {
        "offset_a_m": [float(v) for v in np.asarray(m.offset_a)],
        "offset_b_m": [float(v) for v in np.asarray(m.offset_b)],
        "switch_time_s": float(m.switch_time),
        "offset_c_m": [float(v) for v in np.asarray(m.offset_c)],
        "switch_b_s": float(m.switch_b),
        "anchor": "start" if float(m.anchored) > 0.5 else "hrov",
        "tether_slack_m": round(float(m.slack_of()), 6),
    }


def classify(
    config,
    params,
    scenario,
    n_steps: int,
    model: str,
    key: jax.Array | None = None,
    settings: SearchSettings = DEFAULT_SETTINGS,
    prove: bool = True,
) -> Classification:
    """Classify ONE scenario (host function; the kernels are jitted): the search of
    :func:`avoid.many.classify_many` on a batch of one, so that a sweep's classes
    and reference margins are those of ``ttavo avoid`` on its exported encounters.

    Args:
        config, params, scenario: as for ``sim.rollout.rollout`` (no batch axis).
        n_steps: K, model: the scenario's run length and USV model.
        key: PRNG key of the stage-2 search (default: key 0; results are
            deterministic per key).
        settings: search settings.
        prove: try the proof of unavoidability where no certificate is found.
    """
    from ttavo_jax.avoid.many import classify_many

    start = time.perf_counter()
    key = jax.random.key(0) if key is None else key
    one = jax.tree.map(lambda x: np.asarray(x)[None], scenario)
    outcome = classify_many(
        config, params, one, n_steps, model, [key], settings, prove=False
    )[0]
    found, m, stage = outcome.cls == AVOIDABLE, outcome.maneuver, outcome.stage
    ref, d_min, t_min = certify(config, params, scenario, m, n_steps, model)
    record = maneuver_record(m)
    if found and d_min > 0 and t_min > 0:
        proof = {"argument": "certificate", "search_stage": stage, "maneuver": record}
        return Classification(
            AVOIDABLE, d_min, t_min, ref, record, proof, time.perf_counter() - start
        )
    proof: dict[str, Any] = {"argument": "none", "best_maneuver": record}
    cls = UNDECIDED
    if prove:
        from ttavo_jax.avoid.proof import proof_record, prove_unavoidable

        result = prove_unavoidable(params, scenario, n_steps, model)
        if bool(result.proven):
            cls, proof = UNAVOIDABLE, proof_record(result)
        else:
            proof["proof_attempt"] = proof_record(result)
    return Classification(
        cls, d_min, t_min, ref, record, proof, time.perf_counter() - start
    )
