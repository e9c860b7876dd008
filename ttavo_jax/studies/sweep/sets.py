"""A sweep's fixed encounters (``[sweep] situations``) as the generator's pytrees.

:func:`situation_batch` turns the sweep's ``(name, spec)`` situations
(:mod:`ttavo_jax.config.situations`) into the host pytrees (Scenario,
EncounterInfo) that :func:`ttavo_jax.sim.encounters.generate_batch` returns, so the
sweep runs, tabulates, classifies and exports them like generated encounters.
The EncounterInfo columns that describe a draw are computed from the geometry:
``course_rel_deg`` is the course relative to the route's first leg, ``cpa_time`` and
``miss_distance`` the straight-line closest approach to the HROV's nominal track on
that leg (+ port side), and ``vessel_type`` the COLREG sector
(:func:`encounter_type`).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np

from ttavo_jax.sim import encounters
from ttavo_jax.sim.build import build
from ttavo_jax.sim.encounters import EncounterInfo
from ttavo_jax.sim.spec import ObstacleSpec, ScenarioSpec


def _wrap(deg: float) -> float:
    d = math.fmod(deg, 360.0)
    d = d - 360.0 if d > 180.0 else d
    return d + 360.0 if d <= -180.0 else d


def encounter_type(rel_pos: Any, own_heading: float, target_heading: float) -> int:
    """COLREG sector code (:data:`encounters.ENCOUNTER_TYPES`) of a target.

    Args:
        rel_pos: (2,) m, target minus own position.
        own_heading, target_heading: deg, counter-clockwise from +x.

    Head-on: courses within 180 ± 6° and the target within 6° of the bow;
    overtaking: the own ship more than 22.5° abaft the target's beam; overtaken:
    the target more than 22.5° abaft the own ship's beam on a course within 67.5°;
    else crossing, starboard (clockwise side) or port.
    """
    ang = math.degrees(math.atan2(rel_pos[1], rel_pos[0]))
    bearing = _wrap(own_heading - ang)  # clockwise from the own bow
    back = _wrap(target_heading - (ang + 180.0))  # own ship seen from the target
    diff = abs(_wrap(target_heading - own_heading))
    if diff > 174.0 and abs(bearing) < 6.0:
        return encounters.HEAD_ON
    if abs(back) > 112.5:
        return encounters.OVERTAKING
    if abs(bearing) > 112.5 and diff < 67.5:
        return encounters.OVERTAKEN
    return encounters.CROSSING_STARBOARD if bearing > 0 else encounters.CROSSING_PORT


def vessel_geometry(spec: ScenarioSpec, o: ObstacleSpec) -> tuple[float, ...]:
    """(type code, course_rel deg, signed miss m, t_cpa s) of one obstacle against
    the HROV's nominal track on the route's first leg."""
    (x0, y0), (x1, y1) = spec.route[0], spec.route[min(1, len(spec.route) - 1)]
    own_heading = math.degrees(math.atan2(y1 - y0, x1 - x0)) if spec.route[1:] else 0.0
    h = math.radians(own_heading)
    own_v = (spec.hrov_speed * math.cos(h), spec.hrov_speed * math.sin(h))
    t = math.radians(o.heading_deg)
    rel_p = (o.position[0] - x0, o.position[1] - y0)
    rel_v = (o.speed * math.cos(t) - own_v[0], o.speed * math.sin(t) - own_v[1])
    v2 = rel_v[0] ** 2 + rel_v[1] ** 2
    t_cpa = -(rel_p[0] * rel_v[0] + rel_p[1] * rel_v[1]) / v2 if v2 > 0 else 0.0
    miss_x, miss_y = rel_p[0] + rel_v[0] * t_cpa, rel_p[1] + rel_v[1] * t_cpa
    side = -math.sin(h) * miss_x + math.cos(h) * miss_y  # > 0: port of the course
    miss = math.hypot(miss_x, miss_y) * (1.0 if side >= 0 else -1.0)
    kind = encounter_type(rel_p, own_heading, o.heading_deg)
    return kind, _wrap(o.heading_deg - own_heading), miss, t_cpa


def _info(spec: ScenarioSpec, slots: int, dtype: Any) -> EncounterInfo:
    """The EncounterInfo of one situation (NaN / −1 in unused slots)."""
    n = len(spec.obstacles)
    rows = [vessel_geometry(spec, o) for o in spec.obstacles]

    def col(values, fill=np.nan):
        out = np.full(slots, fill, dtype)
        out[:n] = values
        return out

    vt = np.full(slots, -1, np.int32)
    vt[:n] = [r[0] for r in rows]
    seed = spec.noise_seed if isinstance(spec.noise_seed, int) else 0
    return EncounterInfo(
        n_vessels=np.int32(n),
        vessel_type=vt,
        length=col([o.length for o in spec.obstacles]),
        beam=col([o.beam for o in spec.obstacles]),
        draft=col([o.draft for o in spec.obstacles]),
        speed=col([o.speed for o in spec.obstacles]),
        heading_deg=col([o.heading_deg for o in spec.obstacles]),
        course_rel_deg=col([r[1] for r in rows]),
        miss_distance=col([r[2] for r in rows]),
        cpa_time=col([r[3] for r in rows]),
        route_turns=np.int32(max(0, len(spec.route) - 2)),
        hrov_depth=np.asarray(-spec.hrov_position[2], dtype),
        hrov_speed=np.asarray(spec.hrov_speed, dtype),
        current=np.asarray(spec.current, dtype),
        noise_std=np.asarray([spec.noise_position_std, spec.noise_velocity_std], dtype),
        noise_seed=np.uint32(seed),
    )


def situation_batch(sweep: Any, indices: Any = None):
    """Host pytrees (Scenario, EncounterInfo) of the sweep's situations ``indices``
    (default all), leading axis S, in the sweep's dtype (call under its x64 scope).

    Obstacles use the generator's slot count; routes the larger of the generator's
    waypoint slots and the longest situation route.
    """
    if indices is None:
        indices = np.arange(sweep.scenarios)
    specs = [sweep.situations[int(i)][1] for i in np.asarray(indices)]
    slots = sweep.generator.slots
    waypoints = max(
        [sweep.generator.waypoint_slots] + [len(s.route) for _, s in sweep.situations]
    )
    dtype = np.dtype(sweep.dtype)
    scen, info = [], []
    for spec in specs:
        spec = spec.replace(duration=sweep.duration, dt=sweep.dt)
        scen.append(build(spec, slots, waypoints, dtype).scenario)
        info.append(_info(spec, slots, dtype))
    stacked = [
        jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)
        for trees in (scen, info)
    ]
    return tuple(stacked)
