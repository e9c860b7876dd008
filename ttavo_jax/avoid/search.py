"""The certificate search over maneuvers (docs/avoidability.md, "Search").

Three stages, each vmapped over a batch of scenarios (one scenario per kernel call):

1. a fixed set of constant-offset maneuvers (a polar grid of offsets from the HROV, and
   the same offsets from the USV's start: "wait" near a point) scored on a coarse time
   grid with a cheaper signed distance;
2. for scenarios whose best score is not clearly positive, a cross-entropy search over
   two-phase maneuvers (offset, second offset, switch time), started at the best one,
   stopping early at a maneuver that is safe at every step (``cem``'s ``stop``);
3. the best few maneuvers of each scenario flown again and scored at every step with
   the metrics code (``certificate.verify``): the first that is safe is the certificate.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.avoid.certificate import (
    Maneuver,
    maneuver_scores,
    polar_offsets,
    verify,
    verify_one,
)
from ttavo_jax.core.types import Config, Params, Scenario

RADII = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0)  # m
ANGLES = 16


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """Static search settings (docs/avoidability.md, "Search").

    Attributes:
        stride: steps between the boundary-distance samples of stages 1–2.
        iterations: Newton steps of the signed distance in stages 1–2.
        cem_rounds, cem_population, cem_elites: stage 2 (0 rounds: off).
        cem_starts: stage 2 runs from each of the best ``cem_starts`` stage-1
            maneuvers.
        verify_top: maneuvers per scenario flown in stage 3.
        accept: m, stage-1 score above which stage 2 is skipped.
        taut: run the taut stage (stages 1–3 again with taut maneuvers) where
            stages 1–3 left an encounter without a certificate.
    """

    stride: int = 10
    iterations: int = 8
    cem_rounds: int = 6
    cem_population: int = 192
    cem_elites: int = 16
    cem_starts: int = 3
    verify_top: int = 4
    accept: float = 0.5
    taut: bool = True


DEFAULT_SETTINGS = SearchSettings()


def base_maneuvers(duration: float, dtype: Any, taut: bool = False) -> Maneuver:
    """(C,) stage-1 maneuvers: constant offsets from the HROV, then from the start
    (``taut``: with the taut stage's tether slack, ``Maneuver.taut``)."""
    offsets = polar_offsets(RADII, ANGLES).astype(dtype)
    n = offsets.shape[0]
    offsets = jnp.concatenate([offsets, offsets])
    anchored = jnp.concatenate([jnp.zeros(n, dtype), jnp.ones(n, dtype)])
    switch = jnp.full(2 * n, 2.0 * duration, dtype)
    flag = jnp.full(2 * n, taut, dtype)
    return Maneuver(offsets, offsets, switch, anchored, flag, offsets, switch)


def _stack(maneuvers: list[Maneuver]) -> Maneuver:
    return jax.tree.map(lambda *x: jnp.concatenate(x), *maneuvers)


def _cem_sample(key, mean, std, start, duration, population):
    """(P,) maneuvers around ``mean``: two-phase (a_x, a_y, b_x, b_y, t_s), or
    three-phase (a, b, c, t_s, t_b) if ``mean`` has 8 entries."""
    z = mean + std * jax.random.normal(key, (population, mean.shape[0]), mean.dtype)
    anchored = jnp.full(population, start.anchored, mean.dtype)
    taut = jnp.full(population, start.taut, mean.dtype)
    if mean.shape[0] == 5:
        t_s = jnp.clip(z[:, 4], 0.0, duration)
        never = jnp.full(population, 2.0 * duration, mean.dtype)
        return Maneuver(z[:, 0:2], z[:, 2:4], t_s, anchored, taut, z[:, 2:4], never), z
    t_s, t_b = (jnp.clip(z[:, i], 0.0, duration) for i in (6, 7))
    return Maneuver(z[:, 0:2], z[:, 2:4], t_s, anchored, taut, z[:, 4:6], t_b), z


def _cem_mean(start: Maneuver, duration, phases: int):
    """Initial mean and spread of stage 2 (``phases`` 2) or of the taut stage's
    three-phase search (from a two-phase ``start``: c = b, t_b halfway to the end)."""
    dtype = start.offset_a.dtype
    if phases == 2:
        mean = [start.offset_a, start.offset_b, jnp.asarray([0.5 * duration], dtype)]
        std = [15.0] * 4 + [0.25 * duration]
    else:
        t_s = jnp.minimum(start.switch_time, duration)
        times = jnp.stack([t_s, 0.5 * (t_s + duration)]).astype(dtype)
        mean = [start.offset_a, start.offset_b, start.offset_b, times]
        std = [15.0] * 6 + [0.25 * duration] * 2
    return jnp.concatenate(mean), jnp.asarray(std, dtype)


def _float32_safe(config, params, scenario, m: Maneuver, n_steps, model):
    """() bool: ``m`` flown and scored at every step is safe (stage 3's float32 test:
    min d_bd over every slot, inactive ones +inf, and min m_tet both > 0)."""
    _, d_bd, m_tet, _ = verify_one(config, params, scenario, m, n_steps, model)
    return (jnp.min(d_bd) > 0) & (jnp.min(m_tet) > 0)


def cem(
    config, params, scenario, start: Maneuver, key, n_steps, model, settings, duration,
    phases: int = 2, active=True, stop=False,
):  # fmt: skip
    """Stage 2 for one scenario: (best maneuver, its score, stopped) after
    ``cem_rounds`` (``phases`` 3: the taut stage's three-phase search).

    ``stop`` (traced bool): after a round that raised the best score above 0, fly
    the best maneuver and score it at every step (stage 3's float32 test); if it is
    safe, stop there (``stopped`` True; docs/avoidability.md, "Early stop"). Without
    a stop, the rounds and their bits are those of the full run. ``active`` False
    runs no round (a padding row of a batch).
    """
    dtype = start.offset_a.dtype
    mean, std = _cem_mean(start, duration, phases)
    # Host arrays (search_one calls this unjitted) would meet tracers in the loop.
    scenario = jax.tree.map(jnp.asarray, scenario)

    def round_(carry):
        r, mean, std, best, best_score, _ = carry
        cands, z = _cem_sample(
            jax.random.fold_in(key, r), mean, std, start, duration,
            settings.cem_population,
        )  # fmt: skip
        s = maneuver_scores(
            config, params, scenario, cands, n_steps, model, settings.stride,
            settings.iterations, settings.cem_elites,
        )  # fmt: skip
        order = jnp.argsort(-s)
        elite = z[order[: settings.cem_elites]]
        mean, std = elite.mean(0), elite.std(0) + 1e-3
        i = order[0]
        better = s[i] > best_score
        best = jax.tree.map(lambda a, c: jnp.where(better, c[i], a), best, cands)
        best_score = jnp.maximum(best_score, s[i])
        safe = jax.lax.cond(
            stop & better & (best_score > 0),
            lambda m: _float32_safe(config, params, scenario, m, n_steps, model),
            lambda m: jnp.asarray(False),
            best,
        )
        return r + 1, mean, std, best, best_score, safe

    def more(carry):
        return active & (carry[0] < settings.cem_rounds) & ~carry[5]

    init = (0, mean, std, start, jnp.asarray(-jnp.inf, dtype), jnp.asarray(False))
    _, _, _, best, best_score, stopped = jax.lax.while_loop(more, round_, init)
    return best, best_score, stopped


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """Per scenario of a batch (B,): whether a certificate was found and the maneuver."""

    found: np.ndarray  # (B,) bool
    maneuver: Maneuver  # leaves (B, …)
    d_bd_min: np.ndarray  # (B,) m, of the best verified maneuver
    m_tet_min: np.ndarray  # (B,) m
    stage: np.ndarray  # (B,) int, 1 or 2 (0: none found)


def search_one(
    config: Config,
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str,
    key: jax.Array,
    settings: SearchSettings = DEFAULT_SETTINGS,
) -> tuple[bool, Maneuver, float, float, int]:
    """Search one scenario (host loop; kernels jitted): (found, maneuver, d_bd, m_tet, stage)."""
    duration = float(n_steps) * float(scenario.dt)
    cands = base_maneuvers(duration, scenario.usv_position.dtype)
    scores = maneuver_scores(
        config,
        params,
        scenario,
        cands,
        n_steps,
        model,
        settings.stride,
        settings.iterations,
        max(settings.verify_top, settings.cem_starts),
    )
    order = np.argsort(-np.asarray(scores), kind="stable")
    tops = [
        jax.tree.map(lambda x, i=i: x[i], cands) for i in order[: settings.verify_top]
    ]
    stages = [1] * len(tops)
    if float(scores[order[0]]) < settings.accept and settings.cem_rounds > 0:
        starts = [
            jax.tree.map(lambda x, i=i: x[i], cands)
            for i in order[: settings.cem_starts]
        ]
        runs = [
            cem(
                config,
                params,
                scenario,
                m,
                jax.random.fold_in(key, j),
                n_steps,
                model,
                settings,
                duration,
            )
            for j, m in enumerate(starts)
        ]
        runs.sort(key=lambda r: -float(r[1]))
        tops, stages = [r[0] for r in runs] + tops, [2] * len(runs) + stages
    fallback = None
    for m, stage in zip(tops, stages, strict=True):
        _, d_bd, m_tet, _ = verify(config, params, scenario, m, n_steps, model)
        d, t = float(jnp.min(d_bd)), float(jnp.min(m_tet))
        if d > 0 and t > 0:
            return True, m, d, t, stage
        if fallback is None or min(d, t) > min(fallback[2], fallback[3]):
            fallback = (False, m, d, t, 0)
    return fallback
