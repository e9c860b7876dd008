"""The batched classification (avoid.many) decides as ``classify`` does, encounter by
encounter, and its float64 check gives ``classify.certify``'s bits."""

from __future__ import annotations

import jax
import numpy as np

from ttavo_jax.avoid import many
from ttavo_jax.avoid.classify import certify, classify
from ttavo_jax.avoid.search import SearchSettings
from ttavo_jax.config.sweep import load_sweep
from ttavo_jax.sim import encounters
from ttavo_jax.studies.avoid.batch import take

# A small search (one stage-2 round) on short encounters of the default generator:
# the same code paths as the default settings, at a fraction of the compile time.
SETTINGS = SearchSettings(cem_rounds=1, cem_population=32, cem_elites=4, accept=3.0)
N_STEPS = 200


def _encounters(n: int):
    sweep = load_sweep(None)
    scen, _ = encounters.generate_batch(
        sweep.generator, sweep.seed, np.arange(n), 20.0, 0.1, "float32"
    )
    p = sweep.points[0]
    return p.config(), p.params(jax.numpy.float32), p.model, scen


def test_batched_classes_and_margins_match_one_by_one():
    config, params, model, scen = _encounters(4)
    keys = [jax.random.key(i) for i in range(4)]
    batch = many.classify_many(config, params, scen, N_STEPS, model, keys, SETTINGS)
    stages = set()
    for i, got in enumerate(batch):
        one = classify(
            config, params, take(scen, i), N_STEPS, model, key=keys[i],
            settings=SETTINGS,
        )  # fmt: skip
        assert got.cls == one.cls, i
        assert got.argument == one.proof.get("argument", ""), i
        stages.add(got.stage)
        if got.stage == 1 and one.proof.get("search_stage") == 1:
            # The same maneuver: the same float64 margins, to the bit.
            assert (got.d_bd_min, got.m_tet_min) == (one.d_bd_min, one.m_tet_min), i
    assert 1 in stages
    # The float64 check of the batch is certify's, to the bit.
    pending, _ = many.first_stage(config, params, scen, N_STEPS, model, SETTINGS)
    first = [many._Pending(p.cands[:2], p.stages[:2]) for p in pending]
    chosen, ok, _, d64, t64 = many._check(config, params, scen, first, N_STEPS, model)
    for b in range(2):
        _, d, t = certify(config, params, take(scen, b), chosen[b], N_STEPS, model)
        assert (d, t) == (d64[b], t64[b]), b
