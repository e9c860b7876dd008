"""Imazu's 22 standard encounter situations, scaled to the USV–HROV pair.

Imazu (1987) defines 22 encounters of the own ship with one to three target ships;
the table :data:`SITUATIONS` holds them as implemented by TUD_RL
(``MarWaltz/TUD_RL``, ``tud_rl/envs/_envs/MMG_Imazu.py``, "the 22 ship encounter
situations of Imazu (1987) as detailed in Sawada et al. (2021)"): per target ship the
course (nautical degrees, clockwise from the own ship's course) and the speed ratio
to the own ship; every ship passes the same point at the same time (DCPA = 0).
docs/encounter_sets.md gives the source, the scaling rule and the vessel table.

Scaling (:func:`situation_spec`): the own ship is the pair on its route, the HROV
at (0, 0, −15 m) following +x at ``OWN_SPEED`` (1.2 m/s, the paper's HROV speed and
the default ``cruise_speed``), the USV starting above it. Target ship i moves at
``ratio_i · OWN_SPEED`` on its course and reaches the collision point
``(OWN_SPEED · T_CPA, 0)`` at ``T_CPA`` = 75 s, so the unevaded closest approach is
at 75 s (inside the 40–80 s the encounter sets ask for). Courses map to the scenario
frame (x forward, y to port, headings counter-clockwise) as ``heading_deg = −course``.
Sizes come from :data:`VESSELS`, the paper's three vessels by role.
"""

from __future__ import annotations

import math
from typing import Any

from ttavo_jax.sim.spec import ObstacleSpec, ScenarioSpec

PREFIX = "imazu-"
OWN_SPEED = 1.2  # m/s, HROV speed along the route (= default cruise_speed)
HROV_DEPTH = 15.0  # m
T_CPA = 75.0  # s, time of the unevaded closest approach
DURATION = 150.0  # s
DT = 0.1  # s
ROUTE_LENGTH = 400.0  # m
# TUD_RL runs the overtaken ship at 0.7 propeller revolutions per second against
# 1.8 for the others; in steady state the MMG model's speed is proportional to the
# revolutions (thrust and resistance both scale with the square), so 0.7 / 1.8.
SLOW_RATIO = 0.7 / 1.8

# Vessel size table (length, beam, draft in m): the paper's three vessels by role.
VESSELS = {
    "head-on": (12.0, 7.0, 2.0),
    "crossing": (4.0, 2.0, 1.0),
    "overtaking": (4.5, 2.5, 1.5),
}

# Situation number → target ships (course in nautical degrees relative to the own
# ship's course, speed ratio, encounter type as the source describes it).
HO, CS, CP, OT = "head-on", "crossing-starboard", "crossing-port", "overtaking"
_TABLE = {
    1: ((180, HO),),
    2: ((-90, CS),),
    3: ((0, OT),),
    4: ((45, CP),),
    5: ((180, HO), (-90, CS)),
    6: ((-10, CS), (-45, CS)),
    7: ((0, OT), (-45, CS)),
    8: ((180, HO), (-90, CS)),
    9: ((-30, CS), (-90, CS)),
    10: ((-90, CS), (15, CP)),
    11: ((90, CP), (-30, CS)),
    12: ((180, HO), (-45, CS), (-10, CS)),
    13: ((180, HO), (10, CP), (45, CP)),
    14: ((-10, CS), (-45, CS), (-90, CS)),
    15: ((0, OT), (-45, CS), (-90, CS)),
    16: ((45, CP), (90, CP), (-90, CS)),
    17: ((0, OT), (10, CP), (-45, CS)),
    18: ((-135, CS), (-15, CS), (-30, CS)),
    19: ((15, CP), (-15, CS), (-135, CS)),
    20: ((0, OT), (-15, CS), (-90, CS)),
    21: ((-15, CS), (15, CP), (-90, CS)),
    22: ((0, OT), (-45, CS), (-90, CS)),
}
SITUATIONS: dict[int, tuple[dict[str, Any], ...]] = {
    n: tuple(
        {
            "course_deg": float(course),
            "speed_ratio": SLOW_RATIO if kind == OT else 1.0,
            "type": kind,
        }
        for course, kind in ships
    )
    for n, ships in _TABLE.items()
}


def names() -> list[str]:
    """The built-in names ``imazu-01`` … ``imazu-22``."""
    return [f"{PREFIX}{n:02d}" for n in SITUATIONS]


def number(name: str) -> int | None:
    """The situation number of a built-in name (``"imazu-07"`` → 7), else None."""
    if not name.startswith(PREFIX) or name not in names():
        return None
    return int(name[len(PREFIX) :])


def role(kind: str) -> str:
    """The :data:`VESSELS` row of an encounter type (both crossings: ``crossing``)."""
    return "crossing" if kind.startswith("crossing") else kind


def _heading(course_deg: float) -> float:
    """Scenario heading (deg, counter-clockwise from +x, in (−180, 180])."""
    h = -course_deg % 360.0
    return h - 360.0 if h > 180.0 else h


def situation_spec(n: int, planner: str = "tta-vo") -> ScenarioSpec:
    """Imazu situation ``n`` (1…22) as a scenario (module docstring: the scaling).

    Raises:
        KeyError: ``n`` is not 1…22.
    """
    cpa = (OWN_SPEED * T_CPA, 0.0)  # m, where every ship would meet at T_CPA
    obstacles = []
    for ship in SITUATIONS[n]:
        heading = _heading(ship["course_deg"])
        speed = ship["speed_ratio"] * OWN_SPEED
        length, beam, draft = VESSELS[role(ship["type"])]
        h = math.radians(heading)
        x0 = cpa[0] - speed * math.cos(h) * T_CPA
        y0 = cpa[1] - speed * math.sin(h) * T_CPA
        obstacles.append(
            ObstacleSpec(
                length=length,
                beam=beam,
                draft=draft,
                speed=speed,
                heading_deg=heading,
                position=(round(x0, 9) + 0.0, round(y0, 9) + 0.0, 0.0),
            )
        )
    return ScenarioSpec(
        duration=DURATION,
        dt=DT,
        usv_position=(0.0, 0.0, 0.0),
        hrov_position=(0.0, 0.0, -HROV_DEPTH),
        route=((0.0, 0.0), (ROUTE_LENGTH, 0.0)),
        hrov_speed=OWN_SPEED,
        obstacles=tuple(obstacles),
        planner=planner,
    )
