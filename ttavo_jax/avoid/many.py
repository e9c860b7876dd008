"""Classify many encounters at once: :func:`avoid.classify.classify` for a batch.

Each stage of the search (docs/avoidability.md, "Search") and the float64 check run
as kernel calls over the rows of a batch (a ``lax.map`` of the one-scenario kernels
of :mod:`avoid.search` and :mod:`avoid.certificate`; stage 1 one scenario per call),
with fixed shapes: one compilation each. A loop rather than a ``vmap``: it gives the
unbatched kernels' bits (a vmapped float64 norm, and a vmapped stage 2 after a few
rounds, round differently), and each stage-2 row stops on its own. The classes are
those of the one-by-one search (``search.search_one``), or better: stage 2 runs only
where stage 1 gave no certificate, and stops at the first certificate
(:func:`_runs_until_certified`); where the same maneuver is chosen, its margins are
the same bits (``tests/avoid/test_many.py``).

Per batch (:func:`classify_many`):

1. :func:`first_stage`: stage 1 for every row, then stage 3 of its four best;
2. :func:`second_stage`, for the rows still without a certificate whose best score
   is low: stage 2 one start at a time, each run stopping early, its best verified;
   then the one-by-one search's stage 3 for the rows still without one;
3. :func:`taut_stage`, for the rows still without a certificate: the same with a
   0.03 m tether slack (stage 2 for every such row), then a three-phase stage 2
   (:func:`_three_phase`) from the best taut maneuver;
4. the proof, one encounter at a time, for the rows without a certificate.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.avoid.batch_kernels import (
    CEM_BATCH,
    _check,
    _Pending,
    _rows,
    _stack,
    cem_batch,
)
from ttavo_jax.avoid.certificate import maneuver_scores
from ttavo_jax.avoid.search import DEFAULT_SETTINGS, SearchSettings, base_maneuvers

THREE_PHASE_RUNS = 6  # three-phase runs per encounter in the taut stage


@dataclasses.dataclass
class Outcome:
    """One encounter's class, as :func:`classify.classify` gives it (no trajectory).

    Attributes:
        cls: class name; argument: ``"certificate"``, a proof argument or ``""``.
        d_bd_min, m_tet_min: m, float64 margins of the reference maneuver.
        stage: search stage of the certificate (0: none).
        seconds: s, this encounter's share of the batch's wall time.
        maneuver: the certificate's :class:`Maneuver`, else the best one verified.
    """

    cls: str
    argument: str
    d_bd_min: float
    m_tet_min: float
    stage: int
    seconds: float
    maneuver: Any = None  # the certificate, or the best maneuver tried (host leaves)


def first_stage(
    config, params, scenarios, n_steps: int, model: str,
    settings: SearchSettings = DEFAULT_SETTINGS, taut: bool = False,
) -> tuple[list[_Pending], np.ndarray]:  # fmt: skip
    """Stage 1 for B scenarios: each row's stage-1 candidates to verify, and (B,) bool
    whether stage 2 may run (best score below ``settings.accept``; ``taut``: the
    taut stage's maneuvers, and stage 2 for every row)."""
    dt = float(np.asarray(scenarios.dt).reshape(-1)[0])
    cands = base_maneuvers(
        float(n_steps) * dt, np.asarray(scenarios.usv_position).dtype, taut
    )
    # One scenario per call (320 maneuvers wide already): one compilation for every
    # batch size, the taut stage's few rows included.
    n_top = max(settings.verify_top, settings.cem_starts)
    s = np.stack(
        [
            np.asarray(
                maneuver_scores(
                    config, params, _rows(scenarios, b), cands, n_steps, model,
                    settings.stride, settings.iterations, n_top,
                )
            )
            for b in range(int(np.asarray(scenarios.dt).shape[0]))
        ]
    )  # fmt: skip
    pending, needs_cem = [], np.zeros(s.shape[0], bool)
    for b in range(s.shape[0]):
        order = np.argsort(-s[b], kind="stable")
        top = order[:n_top]
        pending.append(_Pending([_rows(cands, i) for i in top], [1] * len(top)))
        low = s[b, order[0]] < settings.accept or taut
        needs_cem[b] = low and settings.cem_rounds > 0
    return pending, needs_cem


def _cem_runs(
    config, params, scenarios, pending, keys, pairs, n_steps, model, settings,
    phases=2, stop=True,
):  # fmt: skip
    """Stage 2 (``phases`` 3: three-phase) of the (row, run) ``pairs``, from
    ``pending[row].cands[run]`` with key ``fold_in(keys[row], run)``,
    :data:`CEM_BATCH` per kernel call (padding rows run no round): (row, run) →
    (best maneuver, its score, stopped early)."""
    dt = float(np.asarray(scenarios.dt).reshape(-1)[0])
    duration = float(n_steps) * dt
    results: dict[tuple[int, int], tuple[Any, float, bool]] = {}
    for start in range(0, len(pairs), CEM_BATCH):
        batch = pairs[start : start + CEM_BATCH]
        padded = batch + [batch[-1]] * (CEM_BATCH - len(batch))
        rows = [b for b, _ in padded]
        starts = _stack([pending[b].cands[j] for b, j in padded])
        ks = jnp.stack([jax.random.fold_in(keys[b], j) for b, j in padded])
        active = np.arange(CEM_BATCH) < len(batch)
        best, score, stopped = cem_batch(
            config, params, _rows(scenarios, rows), starts, ks, active,
            np.full(CEM_BATCH, stop), n_steps, model, settings, duration, phases,
        )  # fmt: skip
        score, stopped = np.asarray(score), np.asarray(stopped)
        for n, pair in enumerate(batch):
            results[pair] = (_rows(best, n), float(score[n]), bool(stopped[n]))
    return results


def _runs_until_certified(
    config, params, scenarios, pending, keys, n_runs, n_steps, model, settings,
    phases, stage,
):  # fmt: skip
    """Runs j = 0…n_runs−1 of stage 2 (``phases`` 3: three-phase) for every row,
    one j at a time, each run stopping at a float32-safe best (docs/avoidability.md,
    "Early stop"); each run's best goes through stage 3 and the float64 check, and
    a row whose run gives a certificate runs no more. A run that stopped at a
    maneuver that fails the float64 check runs again without stopping.

    Returns:
        ({row: ``_check``'s (maneuver, stage, d64, t64)} of the certified rows,
        {(row, j): (best maneuver, score)} of every run of the other rows: those of
        the full runs, bit for bit).
    """
    certified: dict[int, tuple] = {}
    runs: dict[tuple[int, int], tuple[Any, float]] = {}

    def run_and_check(pairs, stop):
        got = _cem_runs(
            config, params, scenarios, pending, keys, pairs, n_steps, model,
            settings, phases, stop,
        )  # fmt: skip
        rows = [b for b, _ in pairs]
        only = [_Pending([got[p][0]], [stage]) for p in pairs]
        m, ok, st, d, t = _check(
            config, params, _rows(scenarios, rows), only, n_steps, model
        )
        redo = []
        for k, p in enumerate(pairs):
            if ok[k]:
                certified[p[0]] = (m[k], int(st[k]), float(d[k]), float(t[k]))
            elif got[p][2]:
                redo.append(p)  # stopped at a maneuver that is no certificate
            else:
                runs[p] = got[p][:2]
        return redo

    for j in range(n_runs):
        pairs = [(b, j) for b in range(len(pending)) if b not in certified]
        if not pairs:
            break
        redo = run_and_check(pairs, True)
        if redo:
            run_and_check(redo, False)
    return certified, runs


def second_stage(
    config, params, scenarios, pending: list[_Pending], keys, n_steps: int, model: str,
    settings: SearchSettings = DEFAULT_SETTINGS,
) -> tuple[list[Any], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Stage 2 and its stage 3 for every row (its stage-1 candidates in ``pending``):
    ``_check``'s (maneuvers, certified, stage, d64, t64).

    The runs from the best stage-1 maneuvers go one start at a time, and stop
    early (:func:`_runs_until_certified`): where a run's best maneuver is a
    certificate, the row is done (avoidable, as it would be after all runs). The
    other rows verify, as ``search.search_one``, every run's best (by score,
    stable), then stage 1's four best: the maneuvers of the full runs, so the
    same result as without the early stop.
    """
    n = len(pending)
    certified, runs = _runs_until_certified(
        config, params, scenarios, pending, keys, settings.cem_starts, n_steps,
        model, settings, 2, 2,
    )  # fmt: skip
    top = settings.verify_top if settings.cem_starts > 1 else 0
    rest = [b for b in range(n) if b not in certified]
    deep = []
    for b in rest:
        best = sorted(
            (runs[(b, j)] for j in range(settings.cem_starts)), key=lambda r: -r[1]
        )
        p = pending[b]
        deep.append(
            _Pending(
                [m for m, _ in best] + p.cands[:top], [2] * len(best) + p.stages[:top]
            )
        )
    return _merge(config, params, scenarios, n, certified, rest, deep, n_steps, model)


def _merge(config, params, scenarios, n, certified, rest, deep, n_steps, model):
    """``_check``'s tuple for n rows: the ``certified`` ones as they are, the
    ``rest`` from a check of their candidates ``deep``."""
    chosen: list[Any] = [None] * n
    ok, stage = np.zeros(n, bool), np.zeros(n, int)
    d64, t64 = np.zeros(n), np.zeros(n)
    for b, (m, st, d, t) in certified.items():
        chosen[b], ok[b], stage[b], d64[b], t64[b] = m, True, st, d, t
    if rest:
        sub = _rows(scenarios, rest)
        m2, ok2, st2, d2, t2 = _check(config, params, sub, deep, n_steps, model)
        for k, b in enumerate(rest):
            chosen[b], ok[b], stage[b] = m2[k], ok2[k], st2[k]
            d64[b], t64[b] = d2[k], t2[k]
    return chosen, ok, stage, d64, t64


def _outcomes(params, scenarios, ok, stage, d64, t64, n_steps, model, prove):
    """The class of every row: a certificate, else the proof where it succeeds."""
    from ttavo_jax.avoid.classes import AVOIDABLE, UNAVOIDABLE, UNDECIDED
    from ttavo_jax.avoid.proof import ARGUMENTS, prove_unavoidable

    out = []
    for b in range(len(ok)):
        d, t = float(d64[b]), float(t64[b])
        if ok[b]:
            out.append(Outcome(AVOIDABLE, "certificate", d, t, int(stage[b]), 0.0))
            continue
        cls, argument = UNDECIDED, "none"
        if prove:
            result = prove_unavoidable(params, _rows(scenarios, b), n_steps, model)
            if bool(result.proven):
                cls, argument = UNAVOIDABLE, ARGUMENTS[int(result.argument)]
        out.append(Outcome(cls, argument, d, t, 0, 0.0))
    return out


def _search(config, params, scenarios, n_steps, model, keys, settings, taut):
    """Stages 1–3 for B rows (taut maneuvers if ``taut``): ``_check``'s (maneuvers,
    certified, stage, d64, t64); stage 2 only where stage 1 gave no certificate."""
    pending, needs = first_stage(
        config, params, scenarios, n_steps, model, settings, taut
    )
    top = settings.verify_top
    first = [_Pending(p.cands[:top], p.stages[:top]) for p in pending]
    chosen, ok, stage, d64, t64 = _check(
        config, params, scenarios, first, n_steps, model
    )
    rows = list(np.flatnonzero(needs & ~ok))
    if rows:
        sub = _rows(scenarios, rows)
        m2, ok2, st2, d2, t2 = second_stage(
            config, params, sub, [pending[b] for b in rows], [keys[b] for b in rows],
            n_steps, model, settings,
        )  # fmt: skip
        for n, b in enumerate(rows):
            ok[b], stage[b], d64[b], t64[b] = ok2[n], st2[n], d2[n], t2[n]
            chosen[b] = m2[n]
    return chosen, ok, stage, d64, t64


def _three_phase(config, params, scenarios, starts, keys, n_steps, model, settings):
    """The taut stage's three-phase search for B rows, from each row's best taut
    maneuver ``starts`` (B host maneuvers), up to :data:`THREE_PHASE_RUNS` runs per
    row, stopping early as stage 2 (:func:`_runs_until_certified`):
    ``_check``'s (maneuvers, certified, stage, d64, t64), stage 6 where certified."""
    n = len(starts)
    pending = [_Pending([m] * THREE_PHASE_RUNS, [6] * THREE_PHASE_RUNS) for m in starts]
    certified, runs = _runs_until_certified(
        config, params, scenarios, pending, keys, THREE_PHASE_RUNS, n_steps, model,
        settings, 3, 6,
    )  # fmt: skip
    rest = [b for b in range(n) if b not in certified]
    deep = []
    for b in rest:
        order = sorted(range(THREE_PHASE_RUNS), key=lambda j, b=b: -runs[(b, j)][1])
        deep.append(_Pending([runs[(b, j)][0] for j in order], [6] * len(order)))
    return _merge(config, params, scenarios, n, certified, rest, deep, n_steps, model)


def taut_stage(config, params, scenarios, found, keys, n_steps, model, settings):
    """The taut stage for the rows of B without a certificate (``found`` (B,) bool
    False): stages 1–3 with taut maneuvers, stage 2 for every such row; then, for
    the rows still without one, the three-phase search from the best taut maneuver.

    Returns (rows, and per row the maneuver, certified, stage (4: a constant
    offset, 5: stage 2, 6: three-phase; 0: none), d64, t64).
    """
    rows = list(np.flatnonzero(~np.asarray(found)))
    if not rows or not settings.taut:
        return [], [], np.zeros(0, bool), np.zeros(0, int), np.zeros(0), np.zeros(0)
    sub, sub_keys = _rows(scenarios, rows), [keys[b] for b in rows]
    chosen, ok, stage, d64, t64 = _search(
        config, params, sub, n_steps, model, sub_keys, settings, True
    )
    stage = np.where(ok, stage + 3, 0)
    rest = list(np.flatnonzero(~ok))
    if rest and settings.cem_rounds > 0:
        out = _three_phase(
            config, params, _rows(sub, rest), [chosen[b] for b in rest],
            [jax.random.fold_in(sub_keys[b], 3) for b in rest], n_steps, model,
            settings,
        )  # fmt: skip
        for n, b in enumerate(rest):
            m, ok_n, _, d, t = (x[n] for x in out)
            if ok_n or min(d, t) > min(d64[b], t64[b]):
                chosen[b], ok[b], d64[b], t64[b] = m, ok_n, d, t
                stage[b] = 6 if ok_n else 0
    return rows, chosen, ok, stage, d64, t64


def classify_many(
    config, params, scenarios, n_steps: int, model: str, keys,
    settings: SearchSettings = DEFAULT_SETTINGS, prove: bool = True,
) -> list[Outcome]:  # fmt: skip
    """Classify B scenarios (leading axis) in one pass of each stage.

    Stage 2 runs only for an encounter whose best stage-1 score is below
    ``settings.accept`` AND whose stage-1 candidates gave no certificate (a
    certificate from stage 1 is as good as one from stage 2: both are verified in
    float64), and its other starts only where the first start gave none
    (:func:`second_stage`). An encounter's class is therefore the one-by-one
    search's, or better: the taut stage (:func:`taut_stage`) runs only for the
    encounters that stages 1–3 left without a certificate. Where it finds none
    either, the reference is the one of larger min(d_bd,min, m_tet,min).

    Args:
        config, params: static config and ONE parameter point (no batch axis).
        scenarios: Scenario pytree with a leading axis B (host arrays).
        n_steps, model: run length and USV model.
        keys: B PRNG keys of stage 2 (``classify``'s ``key`` per encounter).
        settings, prove: as for :func:`classify.classify`.

    Returns:
        B :class:`Outcome` (``seconds``: the batch's wall time shared equally).
    """
    start = time.perf_counter()
    chosen, ok, stage, d64, t64 = _search(
        config, params, scenarios, n_steps, model, keys, settings, False
    )
    taut = taut_stage(config, params, scenarios, ok, keys, n_steps, model, settings)
    for n, b in enumerate(taut[0]):
        m, ok_n, st, d, t = (x[n] for x in taut[1:])
        if ok_n or min(d, t) > min(d64[b], t64[b]):
            chosen[b], ok[b], stage[b], d64[b], t64[b] = m, ok_n, st, d, t
    out = _outcomes(params, scenarios, ok, stage, d64, t64, n_steps, model, prove)
    for o, m in zip(out, chosen, strict=True):
        o.maneuver = m
    share = (time.perf_counter() - start) / max(1, len(out))
    for o in out:
        o.seconds = share
    return out
