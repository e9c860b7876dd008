"""Randomised COLREGs encounters for Monte-Carlo sweeps (one scenario per PRNG key).

:func:`generate` draws ONE scenario from a ``jax.random`` key; :func:`generate_batch`
vmaps it over keys. Scenario ``i`` of a sweep with seed ``s`` uses
``fold_in(key(s), i)``, so it does not depend on the sweep size; a redraw (attempt
a > 0, ``[generator] exclude_unavoidable``) uses ``fold_in(fold_in(key(s), i), a)``.

What is drawn (ranges in :class:`EncounterSpec`, all uniform):

* the HROV route (:func:`_route`): it starts at the origin at ``hrov_depth`` and heads
  along +x at ``hrov_speed``; ``route_turns`` legs of ``leg_length`` each turn by
  ``turn_angle_deg``; the last leg lasts the whole run. The USV starts at the origin at
  rest (as in the paper's scenario).
* 1..N vessels (:func:`_vessel_draws`; N = ``vessels[1]`` slots, the rest inactive),
  each with an encounter type relative to the route direction at its CPA time
  (COLREGs terms, seen from the USV–HROV pair), length L, beam B = L / ``beam_ratio``
  and draft D:

  ========================  ==================================  ===================
  type                      vessel course − route course        speed key
  ========================  ==================================  ===================
  ``head-on``               180° ± ``course_spread_deg``         ``speed_head_on``
  ``crossing-starboard``    +``crossing_course_deg`` (from −y)   ``speed_crossing``
  ``crossing-port``         −``crossing_course_deg`` (from +y)   ``speed_crossing``
  ``overtaking``            0° ± spread (pair overtakes it)      ``speed_overtaking``
  ``overtaken``             0° ± spread (it overtakes the pair)  ``speed_overtaken``
  ========================  ==================================  ===================

* CPA-targeted placement (:func:`_place`): each vessel passes at centre distance
  ``|miss|`` from the pair's nominal track p_nom(t) (the HROV's planned horizontal
  position) at time t_cpa. With w = v_obs − v_nom(t_cpa) and n̂ ⊥ w on the route's
  port side, p_obs(0) = p_nom(t_cpa) + miss·n̂ − t_cpa·v_obs (``miss > 0``: port
  side). t_cpa is raised where needed so that the vessel starts at least
  ``start_distance`` + √3L/2 from the pair (straight-route estimate); with route
  turns before t_cpa the placement is exact only for the leg at t_cpa.
* an optional constant current (``current_speed``, uniform direction) and
  obstacle-state noise seen by the planner only (std ``noise_position_std`` m,
  ``noise_velocity_std`` m/s; key from an integer seed, :func:`noise_key_from_seed`).

Obstacle headings are drawn in degrees and converted exactly as the scenario-file
builder does (:func:`ttavo_jax.sim.build.build`), so an exported encounter
(:func:`ttavo_jax.sim.export.scenario_spec`) rebuilds into bit-identical arrays.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.geometry import SQRT3, safe_norm, unit
from ttavo_jax.core.types import Obstacles, Scenario
from ttavo_jax.sim.spec import USV_MODEL_DEFAULTS

ENCOUNTER_TYPES = (
    "head-on",
    "crossing-starboard",
    "crossing-port",
    "overtaking",
    "overtaken",
)
HEAD_ON, CROSSING_STARBOARD, CROSSING_PORT, OVERTAKING, OVERTAKEN = range(5)

# Inactive obstacle slots, as the scenario-file builder pads them.
PAD_POSITION = (1e6, 1e6, 0.0)
PAD_DIMS = (1.0, 1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class EncounterSpec:
    """Static generator settings (hashable); ranges are (low, high), drawn uniformly.

    Attributes:
        encounter: encounter types drawn (uniformly, per vessel) — one or several of
            :data:`ENCOUNTER_TYPES`; ``("mix",)`` is not used here (the sweep file's
            ``"mix"`` maps to all five).
        vessels: (min, max) vessel count; max is the slot count N.
        length: m, vessel length L.
        beam_ratio: L/B.
        draft: m, D.
        miss_distance: m, |centre miss distance| at CPA from the nominal track; the
            side (port/starboard) is drawn with equal probability.
        cpa_time: s, time of the CPA.
        start_distance: m, minimum initial distance of the vessel's domain from the
            pair (t_cpa is raised to satisfy it).
        speed_head_on, speed_crossing, speed_overtaking, speed_overtaken: m/s.
        course_spread_deg: ± course spread of head-on / overtaking / overtaken, deg.
        crossing_course_deg: course offset range of crossing vessels, deg.
        route_turns: (min, max) number of route turns; R = max + 2 waypoint slots.
        turn_angle_deg: route turn angle (positive: to port), deg.
        leg_length: m, length of each leg before the last.
        hrov_depth: m, HROV depth below the surface (positive).
        hrov_speed: m/s.
        current_speed: m/s, constant current magnitude (direction uniform).
        noise_position_std: m, obstacle position noise std seen by the planner.
        noise_velocity_std: m/s, obstacle velocity noise std seen by the planner.
        surge_time_constant, heading_time_constant, yaw_rate_max: first-order USV
            model (s, s, rad/s), fixed.
    """

    encounter: tuple[str, ...] = ENCOUNTER_TYPES
    vessels: tuple[int, int] = (1, 3)
    length: tuple[float, float] = (4.0, 30.0)
    beam_ratio: tuple[float, float] = (2.5, 4.0)
    draft: tuple[float, float] = (0.5, 3.0)
    miss_distance: tuple[float, float] = (0.0, 30.0)
    cpa_time: tuple[float, float] = (30.0, 80.0)
    start_distance: float = 40.0
    speed_head_on: tuple[float, float] = (0.5, 2.5)
    speed_crossing: tuple[float, float] = (0.5, 2.5)
    speed_overtaking: tuple[float, float] = (0.1, 0.6)
    speed_overtaken: tuple[float, float] = (1.8, 3.0)
    course_spread_deg: float = 10.0
    crossing_course_deg: tuple[float, float] = (45.0, 135.0)
    route_turns: tuple[int, int] = (0, 0)
    turn_angle_deg: tuple[float, float] = (-45.0, 45.0)
    leg_length: tuple[float, float] = (60.0, 120.0)
    hrov_depth: tuple[float, float] = (15.0, 15.0)
    hrov_speed: tuple[float, float] = (1.2, 1.2)
    current_speed: tuple[float, float] = (0.0, 0.0)
    noise_position_std: tuple[float, float] = (0.0, 0.0)
    noise_velocity_std: tuple[float, float] = (0.0, 0.0)
    surge_time_constant: float = USV_MODEL_DEFAULTS["surge_time_constant"]
    heading_time_constant: float = USV_MODEL_DEFAULTS["heading_time_constant"]
    yaw_rate_max: float = USV_MODEL_DEFAULTS["yaw_rate_max"]

    def __post_init__(self) -> None:
        for t in self.encounter:
            if t not in ENCOUNTER_TYPES:
                raise ValueError(f"unknown encounter type {t!r}")
        if not self.encounter:
            raise ValueError("encounter must name at least one type")
        lo, hi = self.vessels
        if not 1 <= lo <= hi:
            raise ValueError("vessels must satisfy 1 ≤ min ≤ max")
        lo, hi = self.route_turns
        if not 0 <= lo <= hi:
            raise ValueError("route_turns must satisfy 0 ≤ min ≤ max")

    @property
    def slots(self) -> int:
        """Obstacle slot count N."""
        return int(self.vessels[1])

    @property
    def waypoint_slots(self) -> int:
        """Route slot count R (turns + start + last)."""
        return int(self.route_turns[1]) + 2

    def replace(self, **changes: Any) -> EncounterSpec:
        return dataclasses.replace(self, **changes)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EncounterInfo:
    """What was drawn for one scenario (the sweep's per-scenario table columns).

    Attributes:
        n_vessels: () int32, active vessel count (slots 0..n−1).
        vessel_type: (N,) int32 index into :data:`ENCOUNTER_TYPES` (−1 inactive).
        length, beam, draft: (N,) m.
        speed: (N,) m/s.
        heading_deg: (N,) deg, course (as written to a scenario file).
        course_rel_deg: (N,) deg, course minus the route course at t_cpa.
        miss_distance: (N,) m, signed centre miss distance (+ port side).
        cpa_time: (N,) s, CPA time actually used.
        route_turns: () int32.
        hrov_depth: () m, positive.
        hrov_speed: () m/s.
        current: (2,) m/s.
        noise_std: (2,) position m, velocity m/s.
        noise_seed: () uint32, the scenario file's ``[noise] seed``.
    """

    n_vessels: jax.Array
    vessel_type: jax.Array
    length: jax.Array
    beam: jax.Array
    draft: jax.Array
    speed: jax.Array
    heading_deg: jax.Array
    course_rel_deg: jax.Array
    miss_distance: jax.Array
    cpa_time: jax.Array
    route_turns: jax.Array
    hrov_depth: jax.Array
    hrov_speed: jax.Array
    current: jax.Array
    noise_std: jax.Array
    noise_seed: jax.Array


def noise_key_from_seed(seed: jax.Array) -> jax.Array:
    """(2,) uint32 raw key data of a uint32 noise seed: [0, seed].

    The one seed→key mapping shared with the scenario files: it equals
    :func:`ttavo_jax.sim.build.noise_key_data` (``[seed >> 32, seed & 0xffffffff]``)
    and ``jax.random.key_data(jax.random.PRNGKey(seed))`` for threefry keys.
    """
    seed = jnp.asarray(seed, jnp.uint32)
    return jnp.stack([jnp.zeros((), jnp.uint32), seed])


def scenario_key(seed: jax.typing.ArrayLike, index: jax.Array) -> jax.Array:
    """PRNG key of scenario ``index`` of a sweep with ``seed``."""
    return jax.random.fold_in(jax.random.key(seed), index)


def _scale(u: jax.Array, bounds) -> jax.Array:
    """Uniform draws u ∈ [0, 1) mapped onto [low, high]."""
    lo, hi = (float(x) for x in bounds)
    return lo + (hi - lo) * u


def _integers(u: jax.Array, bounds) -> jax.Array:
    """Uniform integers in [low, high] from draws u ∈ [0, 1)."""
    lo, hi = (int(x) for x in bounds)
    return jnp.clip(jnp.floor(lo + (hi - lo + 1) * u), lo, hi).astype(jnp.int32)


def _route(spec: EncounterSpec, u: jax.Array, duration: jax.Array, speed, dtype):
    """Waypoints (R, 2), real count, leg headings (R−1,) rad, cumulative lengths.

    ``u``: (2·(R−1) + 1,) uniform draws.
    """
    n_legs = spec.waypoint_slots - 1
    n_turns = _integers(u[0], spec.route_turns)
    legs = jnp.arange(n_legs)
    turn = jnp.deg2rad(_scale(u[1 : 1 + n_legs], spec.turn_angle_deg))
    turn = jnp.where((legs >= 1) & (legs <= n_turns), turn, 0.0)
    heading = jnp.cumsum(turn)
    leg = _scale(u[1 + n_legs : 1 + 2 * n_legs], spec.leg_length)
    # The last real leg carries the HROV through the whole run (and 50 m beyond).
    final = speed * duration + 50.0
    leg = jnp.where(legs < n_turns, leg, jnp.where(legs == n_turns, final, 0.0))
    steps = leg[:, None] * unit(heading)
    start = jnp.zeros((1, 2), dtype)
    route = jnp.concatenate([start, jnp.cumsum(steps, axis=0)], axis=0)
    cum = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(leg)])
    return route, n_turns + 2, heading, cum, n_turns


def _nominal(route, heading, cum, speed, t):
    """Nominal (HROV) horizontal position and velocity at time t along the route."""
    s = speed * t
    n_legs = heading.shape[0]
    # Last leg whose start is ≤ s; zero-length padding legs are never selected
    # because the last real leg is longer than the run.
    idx = jnp.clip(jnp.sum(cum[1:-1] <= s), 0, n_legs - 1)
    direction = unit(heading[idx])
    position = route[idx] + (s - cum[idx]) * direction
    return position, speed * direction, heading[idx]


# Speed-range keys of ENCOUNTER_TYPES, in order.
_SPEED_KEYS = ("head_on", "crossing", "crossing", "overtaking", "overtaken")


def _uniform_draws(spec: EncounterSpec, key: jax.Array, dtype):
    """The scenario's uniform draws: scalars (7,), route (2·(R−1)+1,), vessels (9, N).

    Few random calls (each one is a threefry block in the compiled program); also
    returns the uint32 noise seed.
    """
    k_scalar, k_route, k_vessel, k_seed = jax.random.split(key, 4)
    u0 = jax.random.uniform(k_scalar, (7,), dtype)
    ur = jax.random.uniform(k_route, (2 * (spec.waypoint_slots - 1) + 1,), dtype)
    uv = jax.random.uniform(k_vessel, (9, spec.slots), dtype)
    noise_seed = jax.random.bits(k_seed, (), jnp.uint32)
    return u0, ur, uv, noise_seed


def _environment(spec: EncounterSpec, u0: jax.Array):
    """Current (2,) m/s and planner noise std (2,) [m, m/s] from draws u0[2:6]."""
    current_speed = _scale(u0[2], spec.current_speed)
    current_dir = _scale(u0[3], (0.0, 2 * math.pi))
    # Exact zeros without a current (no −0.0, which a scenario file cannot hold).
    current = jnp.where(current_speed > 0, current_speed * unit(current_dir), 0.0)
    noise_std = jnp.stack(
        [_scale(u0[4], spec.noise_position_std), _scale(u0[5], spec.noise_velocity_std)]
    )
    return current, noise_std


def _vessel_draws(spec: EncounterSpec, uv: jax.Array, dtype) -> dict[str, jax.Array]:
    """Per-slot vessel draws from uv (9, N): type, L, B, D (m), speed (m/s), course
    relative to the route (deg), signed miss distance (m), drawn CPA time (s); all (N,).
    """
    allowed = jnp.asarray([ENCOUNTER_TYPES.index(t) for t in spec.encounter])
    kind = allowed[_integers(uv[0], (0, len(spec.encounter) - 1))]
    length = _scale(uv[1], spec.length)
    bounds = [getattr(spec, f"speed_{k}") for k in _SPEED_KEYS]
    speed_lo = jnp.asarray([b[0] for b in bounds], dtype)[kind]
    speed_hi = jnp.asarray([b[1] for b in bounds], dtype)[kind]
    spread = spec.course_spread_deg * (2 * uv[5] - 1)
    crossing = _scale(uv[5], spec.crossing_course_deg)
    course_rel = jnp.select(
        [kind == HEAD_ON, kind == CROSSING_STARBOARD, kind == CROSSING_PORT],
        [180.0 + spread, crossing, -crossing],
        spread,
    ).astype(dtype)
    side = jnp.where(uv[6] < 0.5, 1.0, -1.0).astype(dtype)
    return {
        "kind": kind,
        "length": length,
        "beam": length / _scale(uv[2], spec.beam_ratio),
        "draft": _scale(uv[3], spec.draft),
        "speed": speed_lo + (speed_hi - speed_lo) * uv[4],
        "course_rel": course_rel,
        "miss": side * _scale(uv[7], spec.miss_distance),
        "t_draw": _scale(uv[8], spec.cpa_time),
    }


def _port_normal(w, w_safe, w_ok, route_course):
    """(2,) unit normal to the relative velocity w (norm ``w_safe`` where ``w_ok``),
    on the route's port side (the route's port normal where w ≈ 0)."""
    n_hat = jnp.where(w_ok, jnp.stack([-w[1], w[0]]) / w_safe, 0.0)
    route_dir = unit(route_course)
    n_hat = jnp.where(w_ok, n_hat, jnp.stack([-route_dir[1], route_dir[0]]))
    port = route_dir[0] * n_hat[1] - route_dir[1] * n_hat[0]
    return jnp.where(port < 0, -n_hat, n_hat)


def _place(spec: EncounterSpec, track, course_rel_i, speed_i, miss_i, t_i, length_i):
    """CPA-targeted placement of ONE vessel (module docstring).

    ``track``: (route, leg headings, cumulative lengths, HROV speed) of
    :func:`_nominal`. Returns the heading (deg), the initial horizontal position
    (2,) m and the CPA time used (s).
    """
    # The route course at the drawn CPA time fixes the vessel's course.
    _, _, route_course = _nominal(*track, t_i)
    heading_deg = jnp.rad2deg(route_course) + course_rel_i
    heading_deg = jnp.remainder(heading_deg + 180.0, 360.0) - 180.0
    heading = jnp.deg2rad(heading_deg)  # as sim.build.build converts it
    velocity = speed_i * unit(heading)
    _, v_nom, _ = _nominal(*track, t_i)
    w = velocity - v_nom
    w_norm = safe_norm(w)
    w_ok = w_norm > 1e-6
    w_safe = jnp.where(w_ok, w_norm, 1.0)
    n_hat = _port_normal(w, w_safe, w_ok, route_course)
    # Start outside start_distance (+ the domain's half-length) of the pair.
    clear = spec.start_distance + SQRT3 * length_i / 2
    t_min = jnp.sqrt(jnp.maximum(clear**2 - miss_i**2, 0.0)) / w_safe
    t_cpa = jnp.maximum(t_i, t_min)
    p_nom, _, _ = _nominal(*track, t_cpa)
    p0 = p_nom + miss_i * n_hat - t_cpa * velocity
    return heading_deg, p0, t_cpa


def _obstacles(v: dict[str, jax.Array], p0, heading_deg, active, dtype) -> Obstacles:
    """(N,) obstacle slots from the vessel draws ``v``, padded where inactive."""
    n = active.shape[0]
    position = jnp.concatenate([p0, jnp.zeros((n, 1), dtype)], axis=-1)
    position = jnp.where(active[:, None], position, jnp.asarray(PAD_POSITION, dtype))
    speed = _masked(active, v["speed"], 0.0)
    heading = jnp.deg2rad(heading_deg)
    velocity = speed[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    return Obstacles(
        position=position,
        velocity=velocity,
        heading=heading,
        length=_masked(active, v["length"], PAD_DIMS[0]),
        beam=_masked(active, v["beam"], PAD_DIMS[1]),
        draft=_masked(active, v["draft"], PAD_DIMS[2]),
        active=active,
    )


def _masked(active, x, fill):
    """x where the slot is active, else ``fill`` (in x's dtype)."""
    return jnp.where(active, x, jnp.asarray(fill, x.dtype))


def generate(
    spec: EncounterSpec,
    key: jax.Array,
    duration: jax.Array,
    dt: jax.Array,
    dtype: Any = None,
) -> tuple[Scenario, EncounterInfo]:
    """Draw one encounter scenario.

    Args:
        spec: static generator settings.
        key: PRNG key of this scenario (:func:`scenario_key`).
        duration: s, run length (sizes the route's last leg).
        dt: s, the scenario's Δt.
        dtype: float dtype (default: JAX's default float).

    Returns:
        (Scenario with ``spec.slots`` obstacle slots and ``spec.waypoint_slots``
        route slots, EncounterInfo).
    """
    dtype = dtype or jnp.result_type(float)
    u0, ur, uv, noise_seed = _uniform_draws(spec, key, dtype)
    depth = _scale(u0[0], spec.hrov_depth)
    hrov_speed = _scale(u0[1], spec.hrov_speed)
    route, route_count, leg_heading, cum, n_turns = _route(
        spec, ur, jnp.asarray(duration, dtype), hrov_speed, dtype
    )
    current, noise_std = _environment(spec, u0)
    n_vessels = _integers(u0[6], spec.vessels)
    active = jnp.arange(spec.slots) < n_vessels
    v = _vessel_draws(spec, uv, dtype)
    place = functools.partial(_place, spec, (route, leg_heading, cum, hrov_speed))
    heading_deg, p0, t_cpa = jax.vmap(place)(
        v["course_rel"], v["speed"], v["miss"], v["t_draw"], v["length"]
    )
    heading_deg = _masked(active, heading_deg, 0.0)
    obstacles = _obstacles(v, p0, heading_deg, active, dtype)
    hrov_position = jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), -depth])
    scenario = Scenario(
        dt=jnp.asarray(dt, dtype),
        usv_position=jnp.zeros(3, dtype),
        hrov_position=hrov_position,
        route=route.astype(dtype),
        route_count=jnp.asarray(route_count, jnp.int32),
        hrov_speed=hrov_speed,
        obstacles=obstacles,
        current=current,
        obstacle_noise=noise_std,
        noise_key=noise_key_from_seed(noise_seed),
        surge_time_constant=jnp.asarray(spec.surge_time_constant, dtype),
        heading_time_constant=jnp.asarray(spec.heading_time_constant, dtype),
        yaw_rate_max=jnp.asarray(spec.yaw_rate_max, dtype),
    )
    nan = functools.partial(_masked, active, fill=jnp.nan)
    info = EncounterInfo(
        n_vessels=n_vessels.astype(jnp.int32),
        vessel_type=jnp.where(active, v["kind"], -1).astype(jnp.int32),
        length=nan(v["length"]),
        beam=nan(v["beam"]),
        draft=nan(v["draft"]),
        speed=nan(v["speed"]),
        heading_deg=nan(heading_deg),
        course_rel_deg=nan(v["course_rel"]),
        miss_distance=nan(v["miss"]),
        cpa_time=nan(t_cpa),
        route_turns=n_turns.astype(jnp.int32),
        hrov_depth=depth,
        hrov_speed=hrov_speed,
        current=current,
        noise_std=noise_std,
        noise_seed=noise_seed,
    )
    return scenario, info


def generate_batch(
    spec: EncounterSpec,
    seed: int,
    indices: Any,
    duration: float,
    dt: float,
    dtype: Any = None,
    attempts: Any = None,
) -> tuple[Scenario, EncounterInfo]:
    """Scenarios ``indices`` of a sweep with ``seed`` (vmapped over keys).

    ``attempts`` (B,) redraws scenario i from ``fold_in(key_i, attempt)`` where the
    attempt is > 0 (a generator that skips some encounters; 0 or None: ``key_i``).

    Returns host (numpy) pytrees with a leading batch axis.
    """
    dtype = jnp.dtype(dtype or jnp.result_type(float))
    indices = jnp.asarray(np.asarray(indices, np.uint32))
    if attempts is None:
        attempts = np.zeros(indices.shape, np.uint32)
    attempts = jnp.asarray(np.asarray(attempts, np.uint32))
    seed = jnp.asarray(np.uint32(seed))
    duration, dt = jnp.asarray(duration, dtype), jnp.asarray(dt, dtype)
    out = _generate_batch(spec, seed, indices, attempts, duration, dt, dtype)
    return jax.device_get(out)


@functools.partial(jax.jit, static_argnames=("spec", "dtype"))
def _generate_batch(spec, seed, indices, attempts, duration, dt, dtype):
    def key_of(i, a):
        k0 = scenario_key(seed, i)
        k1 = jax.random.fold_in(k0, a)
        data = jnp.where(a > 0, jax.random.key_data(k1), jax.random.key_data(k0))
        return jax.random.wrap_key_data(data)

    keys = jax.vmap(key_of)(indices, attempts)
    return jax.vmap(lambda key: generate(spec, key, duration, dt, dtype))(keys)


def type_names(vessel_type: Any) -> list[str]:
    """Encounter type names of integer codes (−1 → empty string)."""
    return [ENCOUNTER_TYPES[int(t)] if t >= 0 else "" for t in np.ravel(vessel_type)]
