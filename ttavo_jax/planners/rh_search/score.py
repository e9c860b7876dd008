"""Scoring of rh-search's predicted paths (docs/rh_search.md, steps 5 and 6).

One maneuver's prediction becomes a :class:`PathScore` (:func:`score_path`); a pool of
them gets its margins from the tether term and the screened domain distances
(:func:`score_pool`, ``screen.domain_minima``). rh-search and rh-robust differ only in
the prediction they pass in.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ttavo_jax.core.geometry import safe_norm
from ttavo_jax.core.types import Config, Observation, Params
from ttavo_jax.planners.rh_search import screen as rh_screen

TETHER_SCORE_GAIN = 40.0  # m of margin per m of tether margin (avoid.certificate)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PathScore:
    """One maneuver's prediction as the domain screen and the selection read it.

    A pool has a leading candidate axis C on every field.

    Attributes:
        t: (J,) s from now, the coarse samples.
        usv, hrov: (J, 2) m, predicted positions.
        radius_length: (J,) m, the tether length whose radius scores sample j.
        tether_score: () m, 40·min_j(m_tet,j − slack_j/2).
        cost: () m, mean predicted d_xy (the tracking cost).
    """

    t: jax.Array
    usv: jax.Array
    hrov: jax.Array
    radius_length: jax.Array
    tether_score: jax.Array
    cost: jax.Array


def path_distances(obs: Observation, usv: jax.Array, hrov: jax.Array):
    """d_xy (J,) m and d_UH (J,) m along predicted paths (J, 2), observed depth."""
    depth = obs.usv_position[2] - obs.hrov_position[2]
    d_xy = safe_norm(usv - hrov)
    return d_xy, jnp.sqrt(d_xy**2 + depth**2)


def score_path(memory, t, usv, hrov, d_xy, d3, length, slack) -> PathScore:
    """The :class:`PathScore` of one predicted path and tether schedule.

    ``t`` (J,) s, ``usv`` / ``hrov`` (J, 2) m, ``d_xy`` / ``d3`` / ``length`` (J,) m,
    ``slack`` m (scalar or (J,)): the tether term is 40·min_j(m_tet,j − slack_j/2),
    m_tet = L − d_UH as in ``metrics.step_metrics``.
    """
    # The metrics take r_disc from L of the previous step. Between two coarse
    # samples L moves by up to L̇_rel·h, so the radius of sample j is taken from the
    # longer of L_{j−1} and L_j: never smaller than at any step in between.
    prev = jnp.concatenate([memory.tether_length[None], length[:-1]])
    prev = jnp.maximum(prev, length)
    tether_score = TETHER_SCORE_GAIN * jnp.min(length - d3 - 0.5 * slack)
    return PathScore(t, usv, hrov, prev, tether_score, jnp.mean(d_xy))


def score_pool(
    config: Config,
    params: Params,
    obs: Observation,
    memory,
    pool,
    dt: ArrayLike,
    predict,
) -> tuple[jax.Array, PathScore]:
    """Margins (C,) m of a pool of C maneuvers, and their :class:`PathScore`.

    d_bd and m_tet at each coarse sample are the metrics' (``metrics.step_metrics``
    with ``planner.tether_radius`` from ``PathScore.radius_length``, against the
    predicted obstacles); d_bd is computed exactly only where it may be the
    candidate's minimum and ≤ ``rh_margin_cap`` (``screen.domain_minima``).
    Margin = min(d_bd,min, tether score), exact where ≤ the cap, above it elsewhere.
    ``pool`` is a ``search.Maneuvers`` (leading C), ``memory`` the planner's carry;
    ``predict(params, obs, memory, m, dt)`` scores one maneuver
    (``search.predict_score``; rh-robust passes its own predictions).
    """
    paths = jax.vmap(functools.partial(predict, params, obs, memory, dt=dt))(pool)
    d_bd_min = domain_minima(config, params, obs, paths, per_obstacle=False)
    margin = jnp.minimum(jnp.min(d_bd_min, axis=-1), paths.tether_score)
    return margin, paths


def domain_minima(config, params, obs, paths: PathScore, per_obstacle: bool):
    """(C, N) m, ``screen.domain_minima`` of a pool's paths."""
    return rh_screen.domain_minima(
        config,
        params,
        obs,
        paths.t[0],
        paths.usv,
        paths.hrov,
        paths.radius_length,
        per_obstacle,
    )
