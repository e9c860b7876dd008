"""Certificates of avoidability: a USV and tether trajectory that is safe (docs/avoidability.md).

A certificate is any trajectory of the USV and of the tether length that

* starts from the scenario's initial state and obeys the scenario's vehicle model and
  limits: it is produced by the simulator's own ``usv_step`` from commands whose
  water-relative speed is ≤ ``speed_max`` (so ``first-order`` lags and yaw-rate limits
  hold by construction);
* keeps L_{−1} = L0, L0 ≤ L_k ≤ L_max and −recovery_rate·Δt ≤ L_k − L_{k−1} ≤
  release_rate·Δt;
* is scored by the metrics code of every planner run (``core.metrics.step_metrics`` with
  ``core.envelope.tether_radius`` from the state at step k and L_{k−1}) with
  d_bd,min > 0 and m_tet,min > 0.

The planner's own rules (heading window, starboard side, speed_min) do not apply, and the
obstacles' and the HROV's future is known (no observation noise).

The search space is a family of feedback maneuvers (:class:`Maneuver`): track a target
point that is an offset from the HROV (``anchored = 0``) or from the USV's start
(``anchored = 1``, "wait"), switching offsets once at ``switch_time`` (and, in the
taut stage's three-phase search, once more at ``switch_b``). The tether
schedule of a path is the shortest one the rates allow that keeps L_k ≥ d_UH[k] +
slack (:func:`tether_schedule`; 0.3 m, or 0.03 m for a ``taut`` maneuver): a longer
tether only widens the tether's planar domain.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.envelope import tether_radius
from ttavo_jax.core.geometry import safe_norm, unit
from ttavo_jax.core.metrics import METRIC_ITERATIONS, step_metrics
from ttavo_jax.core.types import Config, Observation, Params, Scenario
from ttavo_jax.core.vehicles import (
    first_route_direction,
    hrov_at,
    obstacles_at,
    usv_at_rest,
    usv_step,
)

TRACKING_GAIN = 0.5  # 1/s, target-tracking gain of the maneuver controller
TETHER_SLACK = 0.3  # m, L_k − d_UH[k] that the tether schedule keeps where it can
TAUT_SLACK = 0.03  # m, the same in the taut stage (docs/avoidability.md, "Search")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Maneuver:
    """One candidate maneuver (docs/avoidability.md, "Search space").

    Attributes:
        offset_a: (2,) m, target offset before ``switch_time``.
        offset_b: (2,) m, target offset from ``switch_time`` on (until ``switch_b``).
        switch_time: () s.
        offset_c: (2,) m, target offset from ``switch_b`` on (three-phase maneuvers
            of the taut stage; the others never reach ``switch_b``).
        switch_b: () s.
        anchored: () 0 → offsets from the HROV's position; 1 → from the USV's start.
        taut: () 0 → the tether schedule keeps L_k − d_UH[k] = :data:`TETHER_SLACK`
            where the rates allow; 1 → :data:`TAUT_SLACK` (:func:`slack_of`).
    """

    offset_a: jax.Array
    offset_b: jax.Array
    switch_time: jax.Array
    anchored: jax.Array
    taut: jax.Array
    offset_c: jax.Array
    switch_b: jax.Array

    def slack_of(self) -> jax.Array:
        """() m, the slack of the tether schedule (in the precision of the call)."""
        return jnp.where(self.taut > 0.5, TAUT_SLACK, TETHER_SLACK)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Reference:
    """A USV and tether trajectory, K steps; names as in the trajectory file (docs/files.md).

    Index k is the state at t_k = k·Δt; ``L_tet[k]`` is the length after step k's update.
    """

    t: jax.Array  # (K,) s
    p_usv: jax.Array  # (K, 3) m
    v_usv: jax.Array  # (K, 2) m/s, ground velocity at t_k
    p_hrov: jax.Array  # (K, 3) m
    v_hrov: jax.Array  # (K, 2) m/s
    speed_cmd: jax.Array  # (K,) m/s, water-relative surge command
    psi_cmd: jax.Array  # (K,) rad
    L_tet: jax.Array  # (K,) m


def _command(scenario: Scenario, params: Params, m: Maneuver, usv, t, hrov_p, hrov_v):
    """Speed (≤ speed_max) and heading that steer toward the maneuver's target at t
    (the HROV at ``hrov_p``, (3,) m, moving at ``hrov_v``, (2,) m/s)."""
    later = jnp.where(t < m.switch_b, m.offset_b, m.offset_c)
    offset = jnp.where(t < m.switch_time, m.offset_a, later)
    base = jnp.where(m.anchored > 0.5, scenario.usv_position[:2], hrov_p[:2])
    feed = jnp.where(m.anchored > 0.5, 0.0, 1.0) * hrov_v
    desired = feed + TRACKING_GAIN * (base + offset - usv.position[:2])
    water = desired - scenario.current
    speed = jnp.minimum(safe_norm(water), params.speed_max)
    heading = jnp.where(
        safe_norm(water) > 0, jnp.arctan2(water[1], water[0]), usv.heading
    )
    return speed, heading


def hrov_track(
    scenario: Scenario, n_steps: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(K,) s times t_k = k·Δt, (K, 3) m HROV positions and (K, 2) m/s velocities:
    the same for every maneuver, so a batch of maneuvers shares them."""
    t = jnp.arange(n_steps).astype(scenario.usv_position.dtype) * scenario.dt
    hp, hv, _ = jax.vmap(hrov_at, in_axes=(None, 0))(scenario, t)
    return t, hp, hv


def fly(
    params: Params, scenario: Scenario, m: Maneuver, n_steps: int, model: str,
    track: tuple[jax.Array, jax.Array, jax.Array] | None = None,
) -> Reference:  # fmt: skip
    """Simulate one maneuver for ``n_steps`` with the scenario's USV model (one scenario).

    ``track``: :func:`hrov_track` of the scenario (computed here if None).
    Returns a :class:`Reference` whose ``L_tet`` is :func:`tether_schedule`'s.
    """
    dt = scenario.dt
    route_dir = first_route_direction(scenario)
    usv0 = usv_at_rest(scenario.usv_position, jnp.arctan2(route_dir[1], route_dir[0]))
    t, hp, hv = hrov_track(scenario, n_steps) if track is None else track

    def step(usv, x):
        t_k, hrov_p, hrov_v = x
        speed, heading = _command(scenario, params, m, usv, t_k, hrov_p, hrov_v)
        rec = (usv.position, usv.velocity, speed, heading)
        return usv_step(model, usv, speed, heading, scenario), rec

    _, (p, v, speed, heading) = jax.lax.scan(step, usv0, (t, hp, hv))
    length = tether_schedule(safe_norm(hp - p), params, dt, m.slack_of())
    return Reference(t, p, v, hp, hv, speed, heading, length)


def tether_schedule(
    distance_3d: jax.Array, params: Params, dt: jax.Array, slack: float = TETHER_SLACK
) -> jax.Array:
    """(K,) m, the shortest L_k within the rates with L_k ≥ d_UH[k] + slack where possible.

    Backward pass: need_k = max_{j ≥ k} (d_UH[j] + slack − L̇_rel·Δt·(j − k)), the
    length that still lets the tether reach every later requirement. Forward pass: L_k
    is need_k clipped into [L_{k−1} − L̇_rec·Δt, min(L_max, L_{k−1} + L̇_rel·Δt)] and
    ≥ L0, with L_{−1} = L0, so the rate and range limits hold by construction.
    """
    k = jnp.arange(distance_3d.shape[0], dtype=distance_3d.dtype)
    up, down = params.release_rate * dt, params.recovery_rate * dt
    need = jax.lax.cummax(distance_3d + slack - up * k, reverse=True) + up * k
    need = jnp.maximum(need, params.tether_length_nominal)

    def step(prev, target):
        hi = jnp.minimum(params.tether_length_max, prev + up)
        length = jnp.clip(
            target, jnp.maximum(prev - down, params.tether_length_nominal), hi
        )
        return length, length

    _, length = jax.lax.scan(step, jnp.asarray(params.tether_length_nominal), need)
    return length


def score(
    config: Config,
    params: Params,
    scenario: Scenario,
    ref: Reference,
    steps: jax.Array,
    iterations: int | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """d_bd (S, N), m_tet (S,), r_tether (S, N) of ``ref`` at the steps ``steps`` (S,).

    The planner runs' metrics code: ``tether_radius`` from the state at step k and
    L_{k−1} (L0 at k = 0), ``step_metrics`` against the true obstacles at t_k.
    ``iterations`` lowers the signed distance's Newton steps for a cheaper search
    (None: the metrics' own count).
    """
    rows, prev = _rows_at(ref, steps, params)
    return _step_metrics(config, params, scenario, rows, prev, iterations)


def _rows_at(ref: Reference, steps, params: Params) -> tuple[Reference, jax.Array]:
    """The S rows ``steps`` of ``ref``, and (S,) m L_{k−1} at them (L0 at k = 0)."""
    prev = jnp.concatenate([params.tether_length_nominal[None], ref.L_tet[:-1]])
    return jax.tree.map(lambda x: x[steps], ref), prev[steps]


def _step_metrics(config, params, scenario, rows: Reference, prev, iterations):
    """:func:`score` of S rows of a reference (leading axis) with their L_{k−1}."""
    route_dir = jnp.zeros(2, rows.p_usv.dtype)
    iters = METRIC_ITERATIONS if iterations is None else iterations

    def one(row: Reference, prev_k):
        true_obs = obstacles_at(scenario.obstacles, row.t)
        obs = Observation(
            row.p_usv, row.v_usv, row.p_hrov, row.v_hrov, route_dir, true_obs
        )
        r = tether_radius(config, params, obs, prev_k)
        d3 = safe_norm(row.p_hrov - row.p_usv)
        dxy = safe_norm(row.p_hrov[:2] - row.p_usv[:2])
        m = step_metrics(
            row.p_usv[:2], true_obs, r, params.hull_radius, row.L_tet, d3, dxy, iters
        )
        return m.d_bd, m.m_tet, r

    return jax.vmap(one)(rows, prev)


def polar_offsets(radii, n_angles: int) -> jax.Array:
    """(len(radii)·n_angles, 2) m, offsets on a polar grid (radius 0 once per angle)."""
    angles = 2 * jnp.pi * jnp.arange(n_angles) / n_angles
    r = jnp.asarray(radii)[:, None]
    return (r[..., None] * unit(angles)[None]).reshape(-1, 2)


COARSE_EVERY = 8  # sample steps per step of the bound (docs/avoidability.md, "Scores")
SCORE_CHUNK = 16  # maneuvers scored exactly per round of the bounded scoring
BOUND_SLACK = 0.01  # m, added to the bound's boundary distance (see scores_one)


def scores_one(
    config: Config,
    params: Params,
    scenario: Scenario,
    maneuvers: Maneuver,
    n_steps: int,
    model: str,
    stride: int,
    iterations: int,
    top: int,
) -> jax.Array:
    """(C,) search scores of C maneuvers (leading axis) on one scenario: exact for
    (at least) the ``top`` best, −inf for maneuvers that cannot be among them.

    score = min(d_bd,min, 40·(m_tet,min − slack/2)), > 0 ⇒ likely safe. The tether
    term caps it at 20·slack (6 m at the default slack) once the schedule keeps its
    slack, so that among schedules that work the one with the wider boundary margin
    wins.

    The path is simulated at every step; the boundary distance is sampled every
    ``stride`` steps (and at the last), with ``iterations`` Newton steps. Every
    maneuver is first scored at every :data:`COARSE_EVERY`-th sample, an upper bound
    (a min over fewer steps); then, best bound first, :data:`SCORE_CHUNK` at a time,
    at the other samples too, until no bound left can reach the ``top`` best scores
    so far (ties ranked by index, as a stable sort does). So the ``top`` best, in a
    stable descending sort, are those of scoring every maneuver at every sample, to
    the bit (docs/avoidability.md, "Scores").
    """
    steps = np.unique(np.r_[np.arange(0, n_steps, stride), n_steps - 1])
    coarse = np.unique(np.r_[np.arange(0, steps.size, COARSE_EVERY), steps.size - 1])
    every = np.arange(steps.size)
    track = hrov_track(scenario, n_steps)

    def d_min(rows, prev, at):
        at_rows = jax.tree.map(lambda x: x[at], rows)
        d_bd, _, _ = _step_metrics(
            config, params, scenario, at_rows, prev[at], iterations
        )
        return jnp.min(d_bd)

    def one(m):
        ref = fly(params, scenario, m, n_steps, model, track)
        rows, prev = _rows_at(ref, steps, params)
        m_tet = ref.L_tet - safe_norm(ref.p_hrov - ref.p_usv)
        tether = 40.0 * (jnp.min(m_tet) - 0.5 * m.slack_of())
        return rows, prev, tether, d_min(rows, prev, coarse)

    rows, prev, tether, d_coarse = jax.lax.map(one, maneuvers, batch_size=64)
    # The same step can round differently in a batch of another shape (XLA's CPU
    # code): BOUND_SLACK keeps the bound above the score all the same.
    bound = jnp.minimum(d_coarse + BOUND_SLACK, tether)

    def exact(idx):
        sub = jax.tree.map(lambda x: x[idx], (rows, prev))
        d_all = jax.vmap(lambda r, p: d_min(r, p, every))(*sub)
        return jnp.minimum(d_all, tether[idx])

    return _exact_top(bound, top, exact)


def _exact_top(bound, top: int, exact_of) -> jax.Array:
    """(C,) exact scores ``exact_of(idx)`` of the maneuvers whose upper ``bound``
    (C,) may place them among the ``top`` best, best bound first; −inf elsewhere."""
    n = bound.shape[0]
    size = SCORE_CHUNK if n % SCORE_CHUNK == 0 else n
    order = jnp.argsort(-bound)  # stable: ties by index
    top = min(top, n)

    def more(carry):
        done, exact = carry[0] * size, carry[1]
        kth = jnp.argsort(-exact)[top - 1]  # the top-th best so far (stable)
        nxt = order[jnp.minimum(done, n - 1)]
        out = (bound[nxt] < exact[kth]) | ((bound[nxt] == exact[kth]) & (nxt > kth))
        return (done < n) & ~((exact[kth] > -jnp.inf) & out)

    def chunk(carry):
        c, exact = carry
        idx = jax.lax.dynamic_slice(order, (c * size,), (size,))
        return c + 1, exact.at[idx].set(exact_of(idx))

    init = (0, jnp.full(n, -jnp.inf, bound.dtype))
    return jax.lax.while_loop(more, chunk, init)[1]


maneuver_scores = jax.jit(
    scores_one,
    static_argnames=("config", "n_steps", "model", "stride", "iterations", "top"),
)


def verify_one(
    config: Config,
    params: Params,
    scenario: Scenario,
    maneuver: Maneuver,
    n_steps: int,
    model: str,
) -> tuple[Reference, jax.Array, jax.Array, jax.Array]:
    """Fly one maneuver and score every step with the metrics code (one scenario).

    Returns (reference, d_bd (K, N), m_tet (K,), r_tether (K, N)).
    """
    ref = fly(params, scenario, maneuver, n_steps, model)
    d_bd, m_tet, r = score(config, params, scenario, ref, jnp.arange(n_steps))
    return ref, d_bd, m_tet, r


verify = jax.jit(verify_one, static_argnames=("config", "n_steps", "model"))
