"""Classify many encounters at once: :func:`avoid.classify.classify` for a batch.

Each stage of the search (docs/avoidability.md, "Search") and the float64 check of
its certificate run as ONE kernel call for a batch of encounters (a ``lax.map`` of
the one-scenario kernels of :mod:`avoid.search` and :mod:`avoid.certificate` over the
encounters), instead of one call per encounter and maneuver. A loop rather than a
``vmap``: it gives the unbatched kernels' bits (a vmapped float64 norm, and a vmapped
stage 2 after a few rounds, round differently) and took less CPU time than the vmap
for stage 1, whose 320 maneuvers per encounter are wide enough. The classes are those
of the one-by-one search (``search.search_one``), or better: stage 2 runs only where
stage 1 gave no certificate, and only as far as it must (:func:`second_stage`), so an
encounter is avoidable wherever the one-by-one search found a certificate; where the
same maneuver is chosen, its reference margins are the same bits
(``tests/avoid/test_many.py``). The proof runs per encounter, for the few without a
certificate.

Per batch (:func:`classify_many`):

1. :func:`first_stage`: stage 1 for every row, then stage 3 of its four best;
2. :func:`second_stage`, for the rows still without a certificate whose best score
   is low: stage 2 from the best stage-1 maneuver, in batches of :data:`CEM_BATCH`
   (encounter, start) pairs, and its stage 3; then the other starts and the
   one-by-one search's stage 3 for the rows still without one;
3. :func:`taut_stage`, for the rows still without a certificate: the same with a
   0.03 m tether slack (stage 2 for every such row), then a three-phase stage 2
   (:func:`_three_phase`) from the best taut maneuver;
4. the proof, one encounter at a time, for the rows without a certificate.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.avoid.certificate import Maneuver, scores_one, verify_one
from ttavo_jax.avoid.search import DEFAULT_SETTINGS, SearchSettings, base_maneuvers, cem

CEM_BATCH = 12  # (encounter, start) pairs per stage-2 kernel call (4 encounters)
CHECK_BATCH = 8  # maneuvers per stage-3 / float64 kernel call (rows run in a loop)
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


# --------------------------------------------------------------------------------------
# Vmapped kernels (one scenario each, batched at the edge).

_S1 = ("config", "n_steps", "model", "stride", "iterations")


@functools.partial(jax.jit, static_argnames=_S1)
def scores_batch(
    config, params, scenarios, maneuvers, n_steps, model, stride, iterations
):
    """(B, C) stage-1 scores of C shared maneuvers on B scenarios (leading axis),
    one scenario after the other in one kernel call."""
    one = functools.partial(
        scores_one, config, params, maneuvers=maneuvers, n_steps=n_steps, model=model,
        stride=stride, iterations=iterations,
    )  # fmt: skip
    # A loop over the scenarios (each is 320 maneuvers wide already): less CPU
    # than a vmap (measured 47.6 against 53.7 ms per encounter), same bits.
    return jax.lax.map(lambda s: one(scenario=s), scenarios)


@functools.partial(
    jax.jit,
    static_argnames=("config", "n_steps", "model", "settings", "duration", "phases"),
)
def cem_batch(
    config, params, scenarios, starts, keys, n_steps, model, settings, duration,
    phases=2,
):  # fmt: skip
    """Stage 2 (``phases`` 3: the taut stage's three-phase search) for B (scenario,
    start maneuver, key) rows, one after the other in one kernel call: (best
    maneuvers, scores)."""

    def one(args):
        scenario, start, key = args
        return cem(
            config, params, scenario, start, key, n_steps, model, settings, duration,
            phases,
        )  # fmt: skip

    # A loop, not a vmap: the one-by-one search's bits (a vmapped run differs in
    # the last float32 bits after a few rounds).
    return jax.lax.map(one, (scenarios, starts, keys))


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "model"))
def margins_batch(config, params, scenarios, maneuvers, n_steps, model):
    """(B,) d_bd,min over the active obstacles and (B,) m_tet,min of B maneuvers
    flown and scored at every step (``certificate.verify``), one per scenario.

    The rows run one after the other (``lax.map``) and give the unbatched kernel's
    bits: in float64, XLA rounds a vmapped 3-vector norm differently.

    Returns also the min over every slot (inactive ones are +inf), as the search's
    float32 stage 3 takes it.
    """

    def one(args):
        scenario, maneuver = args
        _, d_bd, m_tet, _ = verify_one(
            config, params, scenario, maneuver, n_steps, model
        )
        active = jnp.where(scenario.obstacles.active[None], d_bd, jnp.inf)
        return jnp.min(d_bd), jnp.min(active), jnp.min(m_tet)

    # A loop, not a vmap: in float64 a vmapped norm may round differently.
    return jax.lax.map(one, (scenarios, maneuvers))


def _to64(tree):
    def cast(x):
        x = jnp.asarray(x)
        return x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(cast, tree)


def _margins(config, params, scenarios, maneuvers, n_steps, model):
    """:func:`margins_batch` of B rows in calls of :data:`CHECK_BATCH` rows (one
    compilation whatever B; a loop pads nothing but the last call)."""
    n = int(np.asarray(scenarios.dt).shape[0])
    parts = []
    for start in range(0, n, CHECK_BATCH):
        rows = _pad(list(range(start, min(n, start + CHECK_BATCH))), CHECK_BATCH)
        out = margins_batch(
            config, params, _rows(scenarios, rows), _rows(maneuvers, rows), n_steps,
            model,
        )  # fmt: skip
        parts.append(
            [np.asarray(x)[: min(n, start + CHECK_BATCH) - start] for x in out]
        )
    return tuple(np.concatenate(x) for x in zip(*parts, strict=True))


def certify_batch(config, params, scenarios, maneuvers, n_steps, model):
    """(B,) float64 d_bd,min (active obstacles) and m_tet,min (``classify.certify``)."""
    with jax.enable_x64(True):
        _, d, t = _margins(
            config, _to64(params), _to64(scenarios), _to64(maneuvers), n_steps, model
        )
        return d, t


# --------------------------------------------------------------------------------------
# Host orchestration.


def _rows(tree: Any, rows) -> Any:
    rows = np.asarray(rows)
    return jax.tree.map(lambda x: np.asarray(x)[rows], tree)


def _pad(rows: list[int], size: int) -> list[int]:
    """``rows`` padded to ``size`` with its last entry (fixed shapes: one compile)."""
    return rows + [rows[-1]] * (size - len(rows))


@dataclasses.dataclass
class _Pending:
    """Per encounter of a batch: the candidates to verify, in order, with stages."""

    cands: list[Any]  # Maneuver leaves as host arrays (one maneuver)
    stages: list[int]


def _take_maneuver(tree: Any, i: int) -> Maneuver:
    return jax.tree.map(lambda x: np.asarray(x)[i], tree)


def _stack(ms: list[Any]) -> Any:
    return jax.tree.map(lambda *x: np.stack(x), *ms)


def _verify_first_safe(config, params, scenarios, pending, n_steps, model):
    """Stage 3 for every row: (maneuver, found, stage) as ``search.search_one``.

    Round r verifies the r-th candidate of each row still without a safe one (one
    kernel call per round, rows padded to the batch size); the fallback of a row
    without one is its candidate of largest min(d, t), the first on ties.
    """
    n = len(pending)
    chosen: list[Any] = [None] * n
    found, stage = np.zeros(n, bool), np.zeros(n, int)
    best = np.full(n, -np.inf)
    open_rows = list(range(n))
    r = 0
    while open_rows:
        rows = [i for i in open_rows if r < len(pending[i].cands)]
        if not rows:
            break
        ms = _stack([pending[i].cands[r] for i in rows])
        d, _, t = _margins(config, params, _rows(scenarios, rows), ms, n_steps, model)
        d, t = np.asarray(d, float), np.asarray(t, float)
        for j, i in enumerate(rows):
            if d[j] > 0 and t[j] > 0:
                chosen[i], found[i], stage[i] = (
                    pending[i].cands[r],
                    True,
                    pending[i].stages[r],
                )
                open_rows.remove(i)
            elif chosen[i] is None or min(d[j], t[j]) > best[i]:
                chosen[i], best[i] = pending[i].cands[r], min(d[j], t[j])
        r += 1
    return chosen, found, stage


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
    s = np.asarray(
        scores_batch(
            config, params, scenarios, cands, n_steps, model, settings.stride,
            settings.iterations,
        )
    )  # fmt: skip
    pending, needs_cem = [], np.zeros(s.shape[0], bool)
    for b in range(s.shape[0]):
        order = np.argsort(-s[b], kind="stable")
        top = order[: max(settings.verify_top, settings.cem_starts)]
        pending.append(
            _Pending([_take_maneuver(cands, i) for i in top], [1] * len(top))
        )
        low = s[b, order[0]] < settings.accept or taut
        needs_cem[b] = low and settings.cem_rounds > 0
    return pending, needs_cem


def _cem_runs(
    config, params, scenarios, pending, keys, pairs, n_steps, model, settings,
    phases=2,
):  # fmt: skip
    """Stage 2 (``phases`` 3: three-phase) of the (row, start) ``pairs``,
    :data:`CEM_BATCH` per kernel call: (row, start) → (best maneuver, its score)."""
    dt = float(np.asarray(scenarios.dt).reshape(-1)[0])
    duration = float(n_steps) * dt
    results: dict[tuple[int, int], tuple[Any, float]] = {}
    for start in range(0, len(pairs), CEM_BATCH):
        batch = pairs[start : start + CEM_BATCH]
        padded = batch + [batch[-1]] * (CEM_BATCH - len(batch))
        rows = [b for b, _ in padded]
        starts = _stack([pending[b].cands[j] for b, j in padded])
        ks = jnp.stack([jax.random.fold_in(keys[b], j) for b, j in padded])
        best, score = cem_batch(
            config, params, _rows(scenarios, rows), starts, ks, n_steps, model,
            settings, duration, phases,
        )  # fmt: skip
        score = np.asarray(score)
        for n, pair in enumerate(batch):
            results[pair] = (_take_maneuver(best, n), float(score[n]))
    return results


def second_stage(
    config, params, scenarios, pending: list[_Pending], keys, n_steps: int, model: str,
    settings: SearchSettings = DEFAULT_SETTINGS,
) -> tuple[list[Any], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Stage 2 and its stage 3 for every row (its stage-1 candidates in ``pending``):
    ``_check``'s (maneuvers, certified, stage, d64, t64).

    The run from the best stage-1 maneuver comes first, for every row: where its best
    maneuver is a certificate, the row is done (avoidable, as it would be after all
    runs). The other rows run the other starts, and verify, as ``search.search_one``,
    every run's best (by score, stable), then stage 1's four best.
    """
    n = len(pending)
    first = _cem_runs(
        config, params, scenarios, pending, keys, [(b, 0) for b in range(n)],
        n_steps, model, settings,
    )  # fmt: skip
    only = [_Pending([first[(b, 0)][0]], [2]) for b in range(n)]
    chosen, ok, stage, d64, t64 = _check(
        config, params, scenarios, only, n_steps, model
    )
    rest = [b for b in range(n) if not ok[b]]
    if not rest or settings.cem_starts < 2:
        return chosen, ok, stage, d64, t64
    pairs = [(b, j) for b in rest for j in range(1, settings.cem_starts)]
    runs = first | _cem_runs(
        config, params, scenarios, pending, keys, pairs, n_steps, model, settings
    )
    top = settings.verify_top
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
    sub = _rows(scenarios, rest)
    m2, ok2, st2, d2, t2 = _check(config, params, sub, deep, n_steps, model)
    for k, b in enumerate(rest):
        chosen[b], ok[b], stage[b], d64[b], t64[b] = m2[k], ok2[k], st2[k], d2[k], t2[k]
    return chosen, ok, stage, d64, t64


def _check(config, params, scenarios, pending, n_steps, model):
    """Stage 3 and the float64 check: (maneuvers, (B,) certified, stage, d64, t64)."""
    chosen, found, stage = _verify_first_safe(
        config, params, scenarios, pending, n_steps, model
    )
    d64, t64 = certify_batch(config, params, scenarios, _stack(chosen), n_steps, model)
    ok = found & (d64 > 0) & (t64 > 0)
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
    maneuver ``starts`` (B host maneuvers), :data:`THREE_PHASE_RUNS` runs per row:
    ``_check``'s (maneuvers, certified, stage, d64, t64), stage 6 where certified."""
    n = len(starts)
    pending = [_Pending([m] * THREE_PHASE_RUNS, [6] * THREE_PHASE_RUNS) for m in starts]
    pairs = [(b, j) for b in range(n) for j in range(THREE_PHASE_RUNS)]
    runs = _cem_runs(
        config, params, scenarios, pending, keys, pairs, n_steps, model, settings, 3
    )
    best = []
    for b in range(n):
        order = sorted(range(THREE_PHASE_RUNS), key=lambda j, b=b: -runs[(b, j)][1])
        best.append(_Pending([runs[(b, j)][0] for j in order], [6] * len(order)))
    return _check(config, params, scenarios, best, n_steps, model)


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
