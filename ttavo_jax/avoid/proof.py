"""Proof of unavoidability: no USV motion keeps an encounter safe.

Any safe run satisfies, at every planner step k (t_k = kΔt), three necessary conditions
on the USV position p_k (drift frame: x − current·t, where the USV's own motion is
‖w‖ ≤ u_max):

* (R) reach: ‖p_k − p_0 − t_k·current‖ ≤ u_max·t_k;
* (T) tether: ‖p_k,xy − h_k,xy‖ < √(L̄_k² − Δz²), L̄_k = max(L0, min(L_max,
  L0 + L̇_rel·(k+1)Δt)) (L_k ≤ L̄_k, and m_tet > 0 needs ‖h_k − p_k‖ < L_k);
* (O) obstacles: sd(p_k, D_obs,i(t_k)) > r_safe for every active i (r_tether ≥ r_safe).

The proof over-approximates the set S_m of positions at macro step m (planner step m·M)
of the runs that satisfy them at the macro steps 0..m, on a grid of square cells: S_0 is
the cell of p_0 (p_0 itself is checked exactly); S_{m+1} is S_m dilated by u_max·M·Δt
(cell-to-cell box distance), intersected with the cells that MAY contain a point
satisfying (R)(T)(O) at t_{m+1} (1-Lipschitz margins with the half-diagonal r_c = h/√2).
Some S_m = ∅ ⇒ every run is unsafe at some step ≤ m·M: unavoidable. The grid is a
window of n × n cells that follows the HROV in the drift frame by whole cells, so moving
the set between windows is an exact index shift. Everything runs in float64 with a
margin ``margin_m`` in the permissive direction on every check.

Write-up and the re-verification recipe: docs/avoidability.md "Proof of unavoidability".
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.geometry import ellipse_foot, obstacle_semi_axes, safe_sqrt, to_body
from ttavo_jax.core.loop import SPEED_TOLERANCE
from ttavo_jax.core.types import Params, Scenario
from ttavo_jax.core.usv3dof import SPEED_BOUND as SPEED_BOUND_3DOF
from ttavo_jax.core.vehicles import hrov_at, obstacles_at

ARGUMENTS = ("none", "single-time", "propagated")
ARG_NONE, ARG_SINGLE_TIME, ARG_PROPAGATED = 0, 1, 2
KERNEL_CELLS = 6  # static half-width of the dilation kernel, cells
SHIFT_CELLS = 6  # static largest window shift per macro step, cells
MARGIN_M = 0.05  # m, default slack per check (covers a float32 simulation, docs)
GRID_CELLS = 128  # default window size n (cells per side)
MACRO_STEPS = 20  # default planner steps per macro step M
MIN_CELL_M = 1e-3  # m, smallest cell size
FOOT_ITERATIONS, FOOT_BISECTIONS = 3, 4  # approximate foot point (bound stays exact)
BAND_PER_SIDE = 4  # foot points per obstacle and macro step: 4n (a curve's band)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Proof:
    """Result of :func:`prove_unavoidable` for one scenario (leading axes if batched).

    Cell (i, j) of macro step m has its centre at the drift-frame position
    ``origin + cell_size·(offsets[m] + (i, j))`` m, i.e. at the world position
    ``… + current·m·M·Δt`` at time t_m; ``sets[m, i, j]`` says the cell may hold a
    safe reachable position (i along x, j along y).

    Attributes:
        proven: () bool, unavoidable (proven); False means undecided.
        step: () int32, planner step k of the first empty set (−1 if none): every
            run is unsafe at some step ≤ k.
        argument: () int32 index into :data:`ARGUMENTS`.
        time_s: () s, t_k of ``step`` (−1 if none).
        valid: () bool, the grid's static bounds held (False: never proven).
        origin: (2,) m, drift-frame centre of cell (0, 0) of window 0.
        cell_size: () m, h.
        offsets: (n_macro, 2) int32, window offset of macro step m, cells.
        sets: (n_macro, n, n) bool, S_m.
        safe_cells: (n_macro,) int32, cells meeting (R)(T)(O) at t_m (single-time set).
        reach_cells: (n_macro,) int32, cells of S_m.
        unchecked: () int32, band cells beyond the foot-point capacity (kept
            unchecked; only ever weakens the proof).
        speed_bound: () m/s, u_max used for (R) and the dilation.
        dt: () s, Δt.
        macro_steps: static M, planner steps per macro step.
        margin_m: static slack per check, m.
    """

    proven: jax.Array
    step: jax.Array
    argument: jax.Array
    time_s: jax.Array
    valid: jax.Array
    origin: jax.Array
    cell_size: jax.Array
    offsets: jax.Array
    sets: jax.Array
    safe_cells: jax.Array
    reach_cells: jax.Array
    unchecked: jax.Array
    speed_bound: jax.Array
    dt: jax.Array
    macro_steps: int = dataclasses.field(metadata=dict(static=True), default=1)
    margin_m: float = dataclasses.field(metadata=dict(static=True), default=MARGIN_M)


class _Timeline(NamedTuple):
    """Per macro step m (leading axis n_macro): what the checks need."""

    t: jax.Array  # (n_macro,) s
    hrov_xy: jax.Array  # (n_macro, 2) m, world
    obstacle_xy: jax.Array  # (n_macro, N, 2) m, world
    tether_reach: jax.Array  # (n_macro,) m, √((L̄ + margin)² − Δz²), 0 if none
    tether_none: jax.Array  # (n_macro,) bool, L̄ + margin ≤ Δz: no position is safe
    drift_hrov: jax.Array  # (n_macro, 2) m, HROV in the drift frame


def speed_bound(scenario: Scenario, params: Params, model: str) -> jax.Array:
    """() m/s, a bound on the USV's water-relative speed ‖w_k‖.

    The simulator executes no speed command above u_max·(1 + SPEED_TOLERANCE)
    (``core.loop.enforce``, whatever the planner; docs/planners.md), so that is the
    command bound ū here. ``kinematic``: ū. ``first-order``: u_{k+1} = (1 − α)u_k + α·u_cmd with
    α = Δt/T_u and u_0 = 0, so |u| ≤ u_max for α ≤ 1, ≤ α·u_max/(2 − α) for
    1 < α < 2, and unbounded (inf: no proof) for α ≥ 2. ``3dof``: the model's own
    bound from its thrust limits, damping and mass (``usv3dof.speed_bound``, about
    3.15 m/s, whatever the commands; docs/avoidability.md).
    """
    u_max = jnp.asarray(params.speed_max) * (1.0 + SPEED_TOLERANCE)
    if model == "kinematic":
        return u_max
    if model == "3dof":
        return jnp.full_like(u_max, SPEED_BOUND_3DOF)
    if model != "first-order":
        raise ValueError(f"unknown USV model {model!r}")
    alpha = scenario.dt / scenario.surge_time_constant
    over = alpha * u_max / jnp.where(alpha < 2, 2 - alpha, 1.0)
    return jnp.where(alpha <= 1, u_max, jnp.where(alpha < 2, over, jnp.inf))


def _timeline(params: Params, scenario: Scenario, n_steps: int, macro: int, margin):
    n_macro = (n_steps - 1) // macro + 1
    k = jnp.arange(n_macro) * macro
    t = k * scenario.dt
    hrov = jax.vmap(hrov_at, in_axes=(None, 0))(scenario, t)[0]
    obs = jax.vmap(obstacles_at, in_axes=(None, 0))(scenario.obstacles, t)
    l0, l_max = params.tether_length_nominal, params.tether_length_max
    released = l0 + params.release_rate * (k + 1) * scenario.dt
    length = jnp.maximum(l0, jnp.minimum(l_max, released)) + margin
    dz = jnp.abs(scenario.hrov_position[2] - scenario.usv_position[2])
    drift = hrov[:, :2] - t[:, None] * scenario.current
    return _Timeline(
        t,
        hrov[:, :2],
        obs.position[..., :2],
        safe_sqrt(length**2 - dz**2),
        length <= dz,
        drift,
    )


def _layout(tl: _Timeline, step_reach, grid: int):
    """Cell size h (), window-0 origin (2,), offsets (n_macro, 2) int32, valid ().

    h is the smallest size with which the window covers every tether disk, the
    dilation fits the static kernel and each window shift fits :data:`SHIFT_CELLS`.
    """
    rho_max = jnp.max(jnp.where(tl.tether_none, 0.0, tl.tether_reach))
    hop = jnp.max(jnp.abs(jnp.diff(tl.drift_hrov, axis=0)), initial=0.0)
    h = jnp.maximum(
        jnp.maximum(2.0 * rho_max / (grid - 2), step_reach / (KERNEL_CELLS - 1)),
        jnp.maximum(hop / (SHIFT_CELLS - 1), MIN_CELL_M),
    )
    # The HROV starts at the centre of cell (n//2, n//2) (not on an edge, where the
    # USV often starts); with the ±h/2 of rounding the offsets, the window reaches
    # (n/2 − 1)·h ≥ rho_max from the HROV on every side.
    origin = tl.drift_hrov[0] - h * (grid // 2)
    valid = jnp.isfinite(h) & jnp.all(jnp.isfinite(tl.drift_hrov))
    h = jnp.where(valid, h, 1.0)
    offsets = jnp.round((tl.drift_hrov - tl.drift_hrov[0]) / h)
    offsets = jnp.where(jnp.isfinite(offsets), offsets, 0).astype(jnp.int32)
    shifts = jnp.abs(jnp.diff(offsets, axis=0))
    valid &= jnp.all(shifts <= SHIFT_CELLS) & (KERNEL_CELLS * h > step_reach)
    return h, origin, offsets, valid


def _kernel(step_reach, h) -> jax.Array:
    """(2K+1, 2K+1) bool: cell offsets whose box distance (cells' closest points) is
    ≤ step_reach m — the cells a point of cell (0, 0) can reach."""
    d = jnp.arange(-KERNEL_CELLS, KERNEL_CELLS + 1)
    gap = jnp.maximum(jnp.abs(d) - 1, 0) * h
    return jnp.hypot(gap[:, None], gap[None, :]) <= step_reach


def _dilate(cells: jax.Array, kernel: jax.Array) -> jax.Array:
    """(H, W) bool: ``cells`` dilated by the symmetric ``kernel`` (2K+1, 2K+1) bool.

    Each kernel row is a centred interval, so the dilation is an OR over the row
    offsets of row-shifted horizontal dilations (cheaper than a convolution on CPU).
    ``cells`` must be empty within K cells of its border (``jnp.roll`` wraps).
    """
    k = KERNEL_CELLS
    widths = jnp.sum(kernel[:, k:], axis=1) - 1  # (2K+1,) half-widths, −1: empty row
    grown = [cells]
    for _ in range(k):
        g = grown[-1]
        grown.append(g | jnp.roll(g, 1, axis=1) | jnp.roll(g, -1, axis=1))
    grown = jnp.stack(grown)  # (K+1, H, W): horizontal dilation by 0..K cells
    out = jnp.zeros_like(cells)
    for d in range(-k, k + 1):
        w = widths[d + k]
        row = grown[jnp.maximum(w, 0)] & (w >= 0)
        out = out | jnp.roll(row, d, axis=0)
    return out


def _advance(cells: jax.Array, kernel: jax.Array, shift: jax.Array) -> jax.Array:
    """(n, n) bool: dilate ``cells`` by ``kernel``, then re-index into the window
    offset by ``shift`` (2,) int32 cells (cell i of the new window = i + shift)."""
    pad = max(KERNEL_CELLS, SHIFT_CELLS)
    grown = _dilate(jnp.pad(cells, pad), kernel)
    return jax.lax.dynamic_slice(grown, (pad + shift[0], pad + shift[1]), cells.shape)


def _bound_hits(x, y, a, b, threshold) -> jax.Array:
    """(…) bool: sd ≤ threshold PROVEN for body-frame points (x, y) m of x²/a² + y²/b².

    Not the signed distance but an exact upper bound on it: for any boundary point q,
    sd(p) ≤ ‖p − q‖ (inside points have sd ≤ 0). q is an approximate foot point (few
    Newton steps) scaled radially onto the ellipse, so the bound is rigorous whatever
    the convergence; it exceeds the distance by < 1e-3 m (tests/avoid/test_proof.py).
    """
    _, fx, fy = ellipse_foot(x, y, a, b, FOOT_ITERATIONS, FOOT_BISECTIONS)
    scale = jnp.sqrt((fx / a) ** 2 + (fy / b) ** 2)  # 1 at convergence
    return jnp.hypot(x - fx / scale, y - fy / scale) <= threshold  # NaN: no hit


def _obstacle_hits(points, need, obstacles, obstacle_xy, threshold, capacity: int):
    """(P, N) bool hits (sd ≤ threshold proven) of (P, 2) points with (P, N) m
    thresholds, and () int32 misses.

    With the gauge s = √(x²/a² + y²/b²): inside points (s ≤ 1) are hits at once
    (threshold ≥ 0); so are points whose radial boundary point p/s is close enough
    (sd ≤ ‖p‖(1 − 1/s)). Outside points with ``need`` (P,) bool whose distance lower
    bound (s − 1)/‖∇s‖ (s convex) is ≤ threshold but are not settled so need the
    foot point: up to ``capacity`` of them per obstacle are gathered; the rest
    (misses, counted) are not hits, which only keeps more cells.
    """
    a, b = obstacle_semi_axes(obstacles.length, obstacles.beam)
    rel = to_body(points[:, None, :] - obstacle_xy, obstacles.heading)  # (P, N, 2)
    x, y = rel[..., 0], rel[..., 1]
    gauge = safe_sqrt((x / a) ** 2 + (y / b) ** 2)
    limit = threshold
    inside = obstacles.active & (gauge <= 1.0) & (limit >= 0)
    outside = obstacles.active & (gauge > 1.0)
    g = jnp.where(outside, gauge, 2.0)
    radial = jnp.hypot(x, y) * (1.0 - 1.0 / g)  # ‖p − p/s‖
    slope = jnp.hypot(x / a**2, y / b**2) / g  # ‖∇s‖
    hit = inside | (outside & (radial <= limit))
    band = outside & ~hit & need[:, None] & ((g - 1.0) <= limit * slope)
    n_points = points.shape[0]
    if capacity >= n_points:
        return hit | (band & _bound_hits(x, y, a, b, limit)), jnp.int32(0)

    def column(band_i, x_i, y_i, a_i, b_i, limit_i):
        idx = jnp.nonzero(band_i, size=capacity, fill_value=n_points)[0]
        src = jnp.minimum(idx, n_points - 1)
        hit = _bound_hits(x_i[src], y_i[src], a_i, b_i, limit_i[src])
        return jnp.zeros(n_points + 1, bool).at[idx].set(hit)[:n_points]

    column = jax.vmap(column, in_axes=(1, 1, 1, 0, 0, 1), out_axes=1)
    hits = column(band, x, y, a, b, limit)
    misses = jnp.sum(jnp.maximum(jnp.sum(band, axis=0) - capacity, 0))
    return hit | hits, misses.astype(jnp.int32)


def radius_floor(params: Params, scenario: Scenario, d_lo, d_hi) -> jax.Array:
    """(…, N) m, a lower bound on r_tether of each obstacle wherever the USV's
    horizontal distance to the HROV lies in [d_lo, d_hi] (…) m.

    docs/avoidability.md, "Tether radius from the geometry". r_tether,i = max(r_safe,
    δ_samp + max over layers of the distance from the USV to the far end, along e₁
    (toward the HROV), of the spheroid's section), and its layers include the USV's
    plane z = 0 and the draft z = −D_i. With L_{k−1} ≥ L0 (``core.loop.tether_limits``):

    * at z = 0 the far end lies at s(L, d) = (L² − d² − Δz²)/(2(L − d)) ≥ s(L0, d)
      while d² + Δz² < L0²; s rises then falls in d, so its minimum over [d_lo, d_hi]
      is at an end;
    * at z = −D_i ≥ −Δz the section contains the point of the segment USV–HROV at that
      depth, d·D_i/Δz from the USV along e₁ (for any L, a taut tether too).

    A USV off z = 0 gets r_safe.
    """
    l0, r_safe = params.tether_length_nominal, params.usv_safety_radius
    dz = jnp.abs(scenario.hrov_position[2] - scenario.usv_position[2])
    d_lo, d_hi = jnp.asarray(d_lo)[..., None], jnp.asarray(d_hi)[..., None]

    def reach(d):
        return (l0**2 - d**2 - dz**2) / (2.0 * (l0 - d))

    slack = (d_hi**2 + dz**2 < l0**2) & (scenario.usv_position[2] == 0)
    surface = jnp.minimum(reach(d_lo), reach(jnp.where(slack, d_hi, 0.0)))
    surface = jnp.where(slack, surface, 0.0)
    draft = scenario.obstacles.draft
    deep = (draft <= dz) & (dz > 0) & (scenario.usv_position[2] == 0)
    segment = jnp.where(deep, d_lo * draft / jnp.where(deep, dz, 1.0), 0.0)
    floor = params.sampling_margin + jnp.maximum(surface, segment)
    return jnp.maximum(r_safe, jnp.where(jnp.isfinite(floor), floor, r_safe))


def _safe_cells(params, scenario, tl_m, offset, h, origin, u_max, margin, grid):
    """(n, n) bool cells that MAY contain a point meeting (R)(T)(O) at t_m, and the
    () int32 band points left unchecked (kept).

    A point y of a cell with centre c has ‖y − c‖ ≤ r_c, and every condition is a
    1-Lipschitz function of the position, so each threshold is relaxed by r_c. A cell
    is dropped only by an affirmative comparison (a NaN never drops one).
    """
    t, hrov_xy, obstacle_xy, tether_reach, tether_none = tl_m
    r_c = h * np.sqrt(0.5)
    idx = jnp.arange(grid)
    cells = jnp.stack(jnp.meshgrid(idx, idx, indexing="ij"), axis=-1) + offset
    drift = origin + h * cells  # (n, n, 2) m
    world = drift + t * scenario.current
    p0 = scenario.usv_position[:2]
    far = jnp.linalg.norm(drift - p0, axis=-1) > u_max * t + r_c + margin  # (R)
    d_xy = jnp.linalg.norm(world - hrov_xy, axis=-1)
    taut = tether_none | (d_xy >= tether_reach + r_c)  # (T)
    floor = radius_floor(params, scenario, jnp.maximum(d_xy - r_c, 0.0), d_xy + r_c)
    threshold = (floor - r_c - margin).reshape(grid * grid, -1)
    hit, misses = _obstacle_hits(
        world.reshape(-1, 2),
        ~(far | taut).reshape(-1),
        scenario.obstacles,
        obstacle_xy,
        threshold,
        BAND_PER_SIDE * grid,
    )  # (O)
    hit = jnp.any(hit, axis=-1).reshape(grid, grid)
    return ~(far | taut | hit), misses


def _start_fails(params, scenario, tl: _Timeline, margin) -> jax.Array:
    """() bool: p_0 itself violates (T) or (O) at step 0 (exact point, no cell)."""
    p0 = scenario.usv_position[:2]
    obs = scenario.obstacles
    d_xy = jnp.linalg.norm(p0 - tl.hrov_xy[0])
    threshold = radius_floor(params, scenario, d_xy[None], d_xy[None]) - margin
    hit, _ = _obstacle_hits(
        p0[None], jnp.ones(1, bool), obs, tl.obstacle_xy[0], threshold, 1
    )
    hit = jnp.any(hit)
    return hit | tl.tether_none[0] | (d_xy >= tl.tether_reach[0])


def _prove_one(
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str,
    grid: int,
    macro: int,
    margin: float,
) -> Proof:
    """The proof for ONE scenario (float64 leaves); see :func:`prove_unavoidable`."""
    tl = _timeline(params, scenario, n_steps, macro, margin)
    u_max = speed_bound(scenario, params, model)
    step_reach = u_max * macro * scenario.dt + margin
    h, origin, offsets, valid = _layout(tl, step_reach, grid)
    valid &= jnp.isfinite(u_max)
    kernel = _kernel(step_reach, h)

    def safe(tl_m, offset):
        args = (tl_m, offset, h, origin, u_max, margin, grid)
        return _safe_cells(params, scenario, *args)

    start_fails = _start_fails(params, scenario, tl, margin)
    i0 = jnp.round((scenario.usv_position[:2] - origin) / h)
    in_grid = jnp.all((i0 >= 0) & (i0 < grid))
    valid &= in_grid | start_fails
    i0 = jnp.where(in_grid, i0, 0).astype(jnp.int32)
    s0 = jnp.zeros((grid, grid), bool).at[i0[0], i0[1]].set(~start_fails)
    keep0, misses0 = safe(tuple(x[0] for x in tl[:5]), offsets[0])

    def body(cells, xs):
        tl_m, offset, shift = xs
        keep, misses = safe(tl_m, offset)
        new = _advance(cells, kernel, shift) & keep
        return new, (new, jnp.sum(keep, dtype=jnp.int32), misses)

    xs = (tuple(x[1:] for x in tl[:5]), offsets[1:], jnp.diff(offsets, axis=0))
    _, (sets, n_keep, misses) = jax.lax.scan(body, s0, xs)
    sets = jnp.concatenate([s0[None], sets])
    safe_cells = jnp.concatenate([jnp.sum(keep0, dtype=jnp.int32)[None], n_keep])
    reach_cells = jnp.sum(sets, axis=(1, 2), dtype=jnp.int32)
    empty = reach_cells == 0
    first = jnp.argmax(empty)
    proven = start_fails | (valid & jnp.any(empty))
    single = start_fails | (safe_cells[first] == 0)
    argument = jnp.where(single, ARG_SINGLE_TIME, ARG_PROPAGATED)
    step = jnp.where(proven, first * macro, -1).astype(jnp.int32)
    return Proof(
        proven=proven,
        step=step,
        argument=jnp.where(proven, argument, ARG_NONE).astype(jnp.int32),
        time_s=jnp.where(proven, step * scenario.dt, -1.0),
        valid=valid,
        origin=origin,
        cell_size=h,
        offsets=offsets,
        sets=sets,
        safe_cells=safe_cells,
        reach_cells=reach_cells,
        unchecked=misses0 + jnp.sum(misses),
        speed_bound=u_max,
        dt=scenario.dt,
        macro_steps=macro,
        margin_m=margin,
    )


_STATIC = ("n_steps", "model", "grid", "macro", "margin")
_prove_jit = jax.jit(_prove_one, static_argnames=_STATIC)


@functools.partial(jax.jit, static_argnames=("params_batched",) + _STATIC)
def _prove_batch_jit(
    params, scenario, params_batched, n_steps, model, grid, macro, margin
):
    one = functools.partial(
        _prove_one, n_steps=n_steps, model=model, grid=grid, macro=macro, margin=margin
    )
    return jax.vmap(one, in_axes=(0 if params_batched else None, 0))(params, scenario)


def _float64(tree: Any) -> Any:
    def cast(x):
        x = jnp.asarray(x)
        return x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(cast, tree)


def prove_unavoidable(
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    grid: int = GRID_CELLS,
    macro: int = MACRO_STEPS,
    margin: float = MARGIN_M,
) -> Proof:
    """Try to prove that no USV motion keeps ONE scenario safe for ``n_steps`` steps.

    Args:
        params, scenario: one encounter (no batch axis); cast to float64 here and
            computed under ``jax.enable_x64(True)``.
        n_steps: K planner steps (static), as for the rollout.
        model: static USV model (``speed_bound``).
        grid: static window size n (cells per side).
        macro: static planner steps per macro step M (intermediate steps dropped).
        margin: static slack in m on every check, permissive direction.

    Returns:
        :class:`Proof` (float64 leaves); ``proven`` False means undecided.
    """
    static = dict(n_steps=n_steps, model=model, grid=grid, macro=macro)
    with jax.enable_x64(True):
        args = (_float64(params), _float64(scenario))
        return _prove_jit(*args, **static, margin=float(margin))


def prove_unavoidable_batch(
    params: Params,
    scenario: Scenario,
    n_steps: int,
    model: str = "kinematic",
    grid: int = GRID_CELLS,
    macro: int = MACRO_STEPS,
    margin: float = MARGIN_M,
) -> Proof:
    """:func:`prove_unavoidable` vmapped over B scenarios (leading axis B).

    ``params`` either has the leading axis B on every leaf or none (shared).
    """
    static = dict(n_steps=n_steps, model=model, grid=grid, macro=macro)
    static.update(params_batched=bool(jnp.ndim(params.speed_max) > 0))
    with jax.enable_x64(True):
        args = (_float64(params), _float64(scenario))
        return _prove_batch_jit(*args, **static, margin=float(margin))


def proof_record(result: Proof) -> dict[str, Any]:
    """JSON-able summary of ONE :class:`Proof` (the ``"proof"`` field of
    ``ttavo avoid --json``): class, step, time, argument, grid and margins."""
    proven = bool(result.proven)
    h = float(result.cell_size)
    macro = int(result.macro_steps)
    return {
        "class": "unavoidable" if proven else "undecided",
        "argument": ARGUMENTS[int(result.argument)] if proven else "none",
        "step": int(result.step) if proven else None,
        "time_s": float(result.time_s) if proven else None,
        "cell_size_m": h,
        "cell_half_diagonal_m": h * float(np.sqrt(0.5)),
        "margin_m": float(result.margin_m),
        "macro_steps": macro,
        "macro_step_s": macro * float(result.dt),
        "grid_cells": list(np.shape(result.sets)[-2:]),
        "speed_bound_m_s": float(result.speed_bound),
        "unchecked_cells": int(result.unchecked),
        "valid": bool(result.valid),
    }
