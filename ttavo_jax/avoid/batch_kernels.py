"""The kernels of the batched classification (``avoid.many``) and their host side.

Each kernel runs one-scenario code (:mod:`avoid.search`, :mod:`avoid.certificate`)
for the rows of a batch, one row after the other (``lax.map``: the unbatched
kernels' bits, docs/avoidability.md, "Batches"), at a fixed number of rows per call
(one compilation). The host helpers take rows of host pytrees, and verify
candidates in order (stage 3 and the float64 check).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.avoid.certificate import verify_one
from ttavo_jax.avoid.search import cem

CEM_BATCH = 12  # (encounter, run) pairs per stage-2 kernel call
CHECK_BATCH = 8  # maneuvers per stage-3 / float64 kernel call (rows run in a loop)


# --------------------------------------------------------------------------------------
# Kernels (one scenario each, looped over the rows at the edge).


@functools.partial(
    jax.jit,
    static_argnames=("config", "n_steps", "model", "settings", "duration", "phases"),
)
def cem_batch(
    config, params, scenarios, starts, keys, active, stop, n_steps, model, settings,
    duration, phases=2,
):  # fmt: skip
    """Stage 2 (``phases`` 3: the taut stage's three-phase search) for B (scenario,
    start maneuver, key, active, stop) rows, one after the other in one kernel call:
    (best maneuvers, scores, stopped) of ``search.cem`` (``active`` False: a padding
    row, no round run; ``stop``: stop at a float32-safe best)."""

    def one(args):
        scenario, start, key, on, early = args
        return cem(
            config, params, scenario, start, key, n_steps, model, settings, duration,
            phases, on, early,
        )  # fmt: skip

    # A loop, not a vmap: the one-by-one search's bits (a vmapped run differs in
    # the last float32 bits after a few rounds), and each row stops on its own.
    return jax.lax.map(one, (scenarios, starts, keys, active, stop))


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
    """Host float64 copy of ``tree`` (NumPy: no compilation per shape)."""

    def cast(x):
        x = np.asarray(x)
        return x.astype(np.float64) if np.issubdtype(x.dtype, np.floating) else x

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
# Host side: rows of host pytrees, and the check of candidates in order.


def _rows(tree: Any, rows) -> Any:
    """Row ``rows`` (an index, or an index list) of every leaf, as host arrays."""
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


def _check(config, params, scenarios, pending, n_steps, model):
    """Stage 3 and the float64 check: (maneuvers, (B,) certified, stage, d64, t64)."""
    chosen, found, stage = _verify_first_safe(
        config, params, scenarios, pending, n_steps, model
    )
    d64, t64 = certify_batch(config, params, scenarios, _stack(chosen), n_steps, model)
    ok = found & (d64 > 0) & (t64 > 0)
    return chosen, ok, stage, d64, t64
