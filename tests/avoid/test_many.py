"""The batched classification (avoid.many) decides as the one-by-one search
(``search.search_one``) did, except that a stage-1 certificate spares stage 2 and the
taut stage may certify what it could not; its
float64 margins are ``classify.certify``'s bits (``classify`` is a batch of one)."""

from __future__ import annotations

import jax
import numpy as np

from ttavo_jax.avoid import many
from ttavo_jax.avoid.classify import AVOIDABLE, UNDECIDED, certify
from ttavo_jax.avoid.search import SearchSettings, search_one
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


def test_batched_classes_and_margins_match_the_search_one_by_one():
    config, params, model, scen = _encounters(3)
    keys = [jax.random.key(i) for i in range(3)]
    batch = many.classify_many(
        config, params, scen, N_STEPS, model, keys, SETTINGS, prove=False
    )
    stages = set()
    for i, got in enumerate(batch):
        # search_one: stage 2 wherever the best stage-1 score is low, first.
        found, m, _, _, stage = search_one(
            config, params, take(scen, i), N_STEPS, model, keys[i], SETTINGS
        )
        _, d, t = certify(config, params, take(scen, i), m, N_STEPS, model)
        old = AVOIDABLE if found and d > 0 and t > 0 else UNDECIDED
        # the taut stage (stages 4-6) runs only where stages 1-3 found nothing
        assert got.cls == old or (old == UNDECIDED and got.stage >= 4), i
        stages.add(got.stage)
        if stage == 1:
            # The same maneuver: the same float64 margins, to the bit.
            assert (got.d_bd_min, got.m_tet_min) == (d, t), i
    assert 1 in stages
