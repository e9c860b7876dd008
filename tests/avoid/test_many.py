"""The batched classification (avoid.many) decides as the one-by-one search
(``search.search_one``) did, except that a stage-1 certificate spares stage 2, an
early-stopped stage 2 may certify with another maneuver, and the taut stage may
certify what it could not; its float64 margins are ``classify.certify``'s bits
(``classify`` is a batch of one). The bounded scores rank the best maneuvers as
scoring every one in full does."""

from __future__ import annotations

import jax
import numpy as np

from ttavo_jax.avoid import many
from ttavo_jax.avoid.certificate import verify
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


# Stage 2 wherever stage 1 leaves a row, three rounds: room for an early stop.
STAGE2 = SearchSettings(cem_rounds=3, cem_population=32, cem_elites=4, accept=1e9)


def _same(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def test_early_stopped_stage_two_returns_a_certificate_and_the_full_runs_class():
    config, params, model, scen = _encounters(3)
    keys = [jax.random.key(i) for i in range(3)]
    pending, _ = many.first_stage(config, params, scen, N_STEPS, model, STAGE2)
    chosen, ok, _, d64, t64 = many.second_stage(
        config, params, scen, pending, keys, N_STEPS, model, STAGE2
    )
    pairs = [(b, j) for b in range(3) for j in range(STAGE2.cem_starts)]
    args = (config, params, scen, pending, keys, pairs, N_STEPS, model, STAGE2)
    full = many._cem_runs(*args, stop=False)
    early = many._cem_runs(*args, stop=True)
    assert any(stopped for _, _, stopped in early.values())  # the path is exercised
    for pair, (m, _, stopped) in early.items():
        assert not full[pair][2]
        if stopped:  # at a maneuver safe at every step, in float32
            sc = take(scen, pair[0])
            _, d_bd, m_tet, _ = verify(config, params, sc, m, N_STEPS, model)
            assert float(d_bd.min()) > 0 and float(m_tet.min()) > 0, pair
        else:  # no stop: the full run, to the bit
            assert _same(full[pair][:2], (m, early[pair][1])), pair
    for b in range(3):
        found, m, _, _, _ = search_one(
            config, params, take(scen, b), N_STEPS, model, keys[b], STAGE2
        )
        _, d, t = certify(config, params, take(scen, b), m, N_STEPS, model)
        # avoidable wherever the full runs (search_one) found a certificate
        assert ok[b] or not (found and d > 0 and t > 0), b
        if ok[b]:  # the certificate returned is one, in float64
            _, d, t = certify(config, params, take(scen, b), chosen[b], N_STEPS, model)
            assert d > 0 and t > 0 and (d, t) == (d64[b], t64[b]), b


def test_bounded_scores_rank_the_best_as_scoring_every_maneuver_at_every_sample():
    from ttavo_jax.avoid.certificate import fly, maneuver_scores, score
    from ttavo_jax.avoid.search import base_maneuvers
    from ttavo_jax.core.geometry import safe_norm

    config, params, model, scen = _encounters(2)
    sc = jax.tree.map(jax.numpy.asarray, take(scen, 1))  # closed over by a jit
    cands = base_maneuvers(N_STEPS * 0.1, np.float32)
    steps = np.unique(np.r_[np.arange(0, N_STEPS, 10), N_STEPS - 1])

    def every_sample(m):
        ref = fly(params, sc, m, N_STEPS, model)
        d_bd, _, _ = score(config, params, sc, ref, steps, 8)
        m_tet = jax.numpy.min(ref.L_tet - safe_norm(ref.p_hrov - ref.p_usv))
        return jax.numpy.minimum(d_bd.min(), 40.0 * (m_tet - 0.5 * m.slack_of()))

    exact = np.asarray(jax.jit(jax.vmap(every_sample))(cands))
    top = 4
    got = maneuver_scores(config, params, sc, cands, N_STEPS, model, 10, 8, top)
    got = np.asarray(got)
    want = np.argsort(-exact, kind="stable")[:top]
    assert np.array_equal(np.argsort(-got, kind="stable")[:top], want)
    np.testing.assert_allclose(got[want], exact[want], rtol=1e-5, atol=1e-5)
    assert np.isneginf(got).any()  # the bound spared some maneuvers
