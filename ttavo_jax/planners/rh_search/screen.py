"""Screened domain margins of rh-search's candidates (docs/rh_search.md, "Score").

A candidate's d_bd,min enters a re-plan only through min(·, rh_margin_cap) (the
selection and the refinement's ranking), the in-risk test d_bd,min ≤ cap, and the sign
of its margin (``pre_empty``). So d_bd at a (candidate, sample, obstacle) triple is
computed exactly — ``metrics.step_metrics`` (30 Newton steps) with
``envelope.tether_radius``, as before — only where a cheap lower bound of it is at most
max(cap, 0) + ``SCREEN_TOL``. Elsewhere the bound (> cap) stands in: every exact value
≤ cap is the same, every value above the cap stays above it, and so every decision is
the one the unscreened search makes.

The bound is sd_lower − r_upper:

* sd_lower, of the signed distance to D_obs: the support line at a boundary point one
  Newton step from the radial point (``geometry.endpoint_bounds``, valid everywhere);
* r_upper, of obstacle i's tether radius r_disc,i at the sample: a layer's radius is
  at most |w₁| + s₁ (the exact-mode value, ``envelope.layer_max_distance``); over the
  depth range [−D_i, 0] of the obstacle's own layers w₁ is linear in the depth and s₁
  largest nearest the spheroid's centre, so r_upper = max(|w₁(0)|, |w₁(−D_i)|) +
  s₁(z*) + δ_samp, at least r_safe; the lower bound r_lower is the larger of the top
  and the bottom layer's values at θ = 0. Three section evaluations per triple instead
  of N_z; with both end layers the bounds are about as tight as the exact radius (on
  the benchmark states the same number of triples is left as with the exact r_disc).

The triples left undecided are found by a prefix count of the mask (``_prefix_count``)
and a binary search in it, and evaluated ``exact_chunk`` triples at a time in a
``while_loop``: as many rounds as the scenario needs (under ``vmap``, as many as the
batch's most crowded scenario needs). Only their minima per (obstacle, candidate) pair
are scattered: a scatter over all the triples cost more than the exact distances.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ttavo_jax.core.envelope import DEGENERATE_MINOR, tether_radius
from ttavo_jax.core.geometry import (
    endpoint_bounds,
    obstacle_semi_axes,
    obstacle_signed_distance,
    safe_sqrt,
)
from ttavo_jax.core.metrics import METRIC_ITERATIONS
from ttavo_jax.core.types import Config, Observation, Obstacles, Params
from ttavo_jax.core.vehicles import obstacles_at

SCREEN_TOL = 0.05  # m, far above the float32 round-off of the bounds and the exact d_bd
EXACT_SHARE = 1 / 32  # share of the triples evaluated exactly per round (static)


def radius_bounds(
    params: Params,
    d_xy: jax.Array,
    usv_z: jax.Array,
    hrov_z: jax.Array,
    tether_length: jax.Array,
    draft: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """(…) m lower and upper bounds of ``envelope.tether_radius`` of an obstacle of
    draft ``draft`` (module docstring).

    r_disc depends on the foci only through their horizontal distance ``d_xy`` and
    their heights ``usv_z`` / ``hrov_z`` (m), so the spheroid and its sections
    (``envelope.tether_spheroid`` / ``cross_section``) are written here on scalar
    components, the HROV on the +x axis of the USV: all arrays broadcast together
    ((C, J) paths against (N, 1, 1) drafts, say) and vectorise. ``tether_length`` m.
    """
    dz = hrov_z - usv_z
    d = jnp.sqrt(d_xy * d_xy + dz * dz)
    over = tether_length <= d
    a = jnp.where(over, d, tether_length) / 2
    b2 = jnp.where(over, 0.0, (tether_length - d) * (tether_length + d) / 4)
    b = jnp.maximum(safe_sqrt(b2), DEGENERATE_MINOR)
    a = jnp.maximum(a, b)
    d_ok = d > 0
    inv_d = 1.0 / jnp.where(d_ok, d, 1.0)
    h = jnp.where(d_ok, d_xy * inv_d, 0.0)  # |e_a,xy|
    ez = jnp.where(d_ok, dz * inv_d, -1.0)
    lam = a * a * ez * ez + b * b * h * h
    inv_lam = 1.0 / jnp.where(lam > 0, lam, 1.0)
    center_z = (usv_z + hrov_z) / 2
    drift = (a - b) * (a + b) * ez * h * inv_lam  # α₀ per m of ζ
    section = a * a * b * b * inv_lam  # s₁² per unit of ρ
    # Made once per path sample, so that XLA does not fuse (recompute) them into the
    # per-obstacle loops (docs/results/performance.md, "rh-search cost, second pass").
    d_xy, inv_lam, drift, section = jax.lax.optimization_barrier(
        (d_xy, inv_lam, drift, section)
    )

    def offset(z):  # w₁ = (c − p_USV)_xy·e₁ + α₀
        return d_xy / 2 + drift * (z - center_z)

    def s1(z):  # the section's larger semi-axis at height z, and ρ
        zeta = z - center_z
        rho = 1.0 - zeta * zeta * inv_lam
        return safe_sqrt(jnp.maximum(rho, 0.0) * section), rho

    widest, _ = s1(jnp.clip(center_z, -draft, 0.0))
    reach = jnp.maximum(jnp.abs(offset(0.0)), jnp.abs(offset(-draft))) + widest
    # Lower: the top and the bottom layer (z = 0 and −D) at θ = 0, where they are
    # clearly non-empty: |w₁ + s₁| ≤ the layer's sampled maximum.
    near = jnp.full_like(reach, -jnp.inf)
    for z in (0.0, -draft):
        layer, rho = s1(z)
        clear = jnp.where(rho > 1e-3, jnp.abs(offset(z) + layer), -jnp.inf)
        near = jnp.maximum(near, clear)
    margin, floor = params.sampling_margin, params.usv_safety_radius
    return jnp.maximum(near + margin, floor), jnp.maximum(reach + margin, floor)


def domain_bounds(
    params: Params,
    obs: Observation,
    seen: Obstacles,
    usv: jax.Array,
    hrov: jax.Array,
    radius_length: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """(N, C, J) m, lower and upper bounds of d_bd = sd − r_disc (module docstring).

    ``seen`` holds the predicted obstacles at the J samples (fields (J, N, …)),
    ``usv`` / ``hrov`` (C, J, 2) m the predicted paths, ``radius_length`` (C, J) m
    the tether length whose radius scores each sample. The obstacle axis leads and
    the samples are last, so that the arithmetic vectorises.
    """
    a, b = obstacle_semi_axes(seen.length.T, seen.beam.T)  # (N, J)
    a, b = a[:, None], b[:, None]
    heading = seen.heading.T[:, None]
    cos, sin = jnp.cos(heading), jnp.sin(heading)
    gap = usv - hrov
    # Contiguous (C, J) components, made once, so that the (N, C, J) loops do not
    # read through the (…, 2) layout (docs/results/performance.md, "rh-search cost,
    # second pass").
    ux, uy, d_xy = jax.lax.optimization_barrier(
        (usv[..., 0], usv[..., 1], jnp.sqrt(gap[..., 0] ** 2 + gap[..., 1] ** 2))
    )
    dx = ux[None] - seen.position[..., 0].T[:, None]  # (N, C, J)
    dy = uy[None] - seen.position[..., 1].T[:, None]
    sd_lower, sd_upper = endpoint_bounds(cos * dx + sin * dy, cos * dy - sin * dx, a, b)
    r_lower, r_upper = radius_bounds(
        params,
        d_xy,
        obs.usv_position[2],
        obs.hrov_position[2],
        radius_length,
        seen.draft[0][:, None, None],  # (N, 1, 1): each obstacle's layers
    )
    return sd_lower - r_upper, sd_upper - r_lower


def domain_minima(
    config: Config,
    params: Params,
    obs: Observation,
    t: jax.Array,
    usv: jax.Array,
    hrov: jax.Array,
    radius_length: jax.Array,
    per_obstacle: bool,
) -> jax.Array:
    """(C, N) m, d_bd,min per candidate and obstacle, exact where it matters.

    ``per_obstacle`` (static) True: every entry is exact where ≤ ``rh_margin_cap``
    (the in-risk test); False: only each row's minimum over the obstacles is (the
    margin), and a triple is also skipped where its lower bound exceeds an upper bound
    of the row's minimum. Elsewhere the value is a lower bound above the cap or above
    the row's minimum; +inf for inactive slots. ``t`` (J,) s are the samples, ``usv``
    / ``hrov`` (C, J, 2) m the predicted paths, ``radius_length`` (C, J) m the tether
    length whose radius scores each sample (``search.score_path``).
    """
    seen = jax.vmap(obstacles_at, (None, 0))(obs.obstacles, t)  # (J, N, …)
    bound, upper = domain_bounds(params, obs, seen, usv, hrov, radius_length)
    active = jnp.broadcast_to(seen.active.T[:, None], bound.shape)
    limit = jnp.maximum(params.rh_margin_cap, 0.0)
    if not per_obstacle:
        row_upper = jnp.min(jnp.where(active, upper, jnp.inf), axis=(0, 2))  # (C,)
        limit = jnp.minimum(limit, row_upper)[None, :, None]
    need = active & (bound <= limit + SCREEN_TOL)

    def exact(flat_index):  # (K,) indices → (K,) d_bd, as metrics.step_metrics
        n, c, j = jnp.unravel_index(flat_index, bound.shape)
        one = jax.tree.map(lambda x: x[j, n], seen)  # (K, …) predicted obstacles
        p, hp = usv[c, j], hrov[c, j]
        sd = obstacle_signed_distance(
            p,
            one.position[:, :2],
            one.heading,
            one.length,
            one.beam,
            METRIC_ITERATIONS,
        )

        def radius(p, hp, length, draft):
            o = dataclasses.replace(
                obs,
                usv_position=jnp.concatenate([p, obs.usv_position[2:]]),
                hrov_position=jnp.concatenate([hp, obs.hrov_position[2:]]),
                obstacles=dataclasses.replace(obs.obstacles, draft=draft[None]),
            )
            return tether_radius(config, params, o, length)[0]

        r = jax.vmap(radius)(p, hp, radius_length[c, j], one.draft)
        return jnp.where(one.active, sd - r, jnp.inf)

    stand_in = jnp.min(jnp.where(need | ~active, jnp.inf, bound), axis=-1)  # (N, C)
    return jnp.minimum(stand_in, _exact_minima(exact, need)).T


def _exact_minima(fn, need: jax.Array) -> jax.Array:
    """(N, C) min over the samples of ``fn`` at the triples where ``need`` (N, C, J)
    bool (+inf where a pair has none).

    The needed triples are found in order by a binary search in the prefix sum of
    ``need`` (no scatter over all the triples: XLA's CPU scatter costs more than the
    exact distances) and evaluated ``exact_chunk`` at a time in a ``while_loop``, in
    as many rounds as there are chunks; their minima per (obstacle, candidate) pair
    are the only scatter. ``fn`` maps (K,) flat triple indices to (K,) values.
    """
    n, c, j = need.shape
    m = n * c * j
    chunk = exact_chunk(m)
    count = _prefix_count(need.reshape(n * c, j)).reshape(-1)  # (m,) nondecreasing
    rounds = (count[-1] + chunk - 1) // chunk  # ⌈needed triples / chunk⌉
    k = jnp.arange(1, chunk + 1, dtype=jnp.int32)

    def body(state):
        r, out = state
        flat = jnp.searchsorted(count, r * chunk + k, side="left")  # the k-th needed
        value = fn(jnp.minimum(flat, m - 1)).astype(out.dtype)
        pair = jnp.where(flat < m, flat // j, n * c)  # n·c: past the last needed
        return r + 1, out.at[pair].min(value, mode="drop")

    dtype = jax.eval_shape(fn, jnp.zeros(chunk, jnp.int32)).dtype
    start = (jnp.zeros((), jnp.int32), jnp.full(n * c, jnp.inf, dtype))
    out = jax.lax.while_loop(lambda s: s[0] < rounds, body, start)[1]
    return out.reshape(n, c)


def _prefix_count(rows: jax.Array) -> jax.Array:
    """(R, J) int32, the number of True entries of ``rows`` (R, J) bool up to and
    including each one, in row-major order: within each row by a product with a
    triangular matrix (exact: counts ≤ J in float32), across the R rows by a short
    cumsum. ``jnp.cumsum`` over all R·J entries costs more on XLA's CPU."""
    j = rows.shape[-1]
    upto = jnp.arange(j)[:, None] <= jnp.arange(j)[None, :]  # (J, J)
    within = jnp.dot(
        rows.astype(jnp.float32),
        upto.astype(jnp.float32),
        precision=jax.lax.Precision.HIGHEST,
    ).astype(jnp.int32)
    total = within[:, -1]
    return within + (jnp.cumsum(total) - total)[:, None]


def exact_chunk(triples: int) -> int:
    """Triples per round of exact evaluation: ``EXACT_SHARE`` of ``triples``, in
    multiples of 64 (static)."""
    return max(64, -(-int(triples * EXACT_SHARE) // 64) * 64)
