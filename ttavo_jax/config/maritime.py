"""maritime-schema traffic situations (DNV's ``trafficgen`` format) in and out.

:func:`load_situation` reads a ``TrafficSituation`` JSON file with the
``maritime-schema`` package's data classes and maps it to a scenario
(docs/encounter_sets.md, "maritime-schema"); :func:`dumps_situation` writes a scenario
back as one. The package is an optional dependency (``pip install
'ttavo_jax[maritime]'``); without it both raise a one-line ConfigError saying so.

The mapping, in one place:

* frame: origin at the own ship's initial position, x north, y west (z up), so a
  course over ground ``cog`` (nautical degrees) is ``heading_deg = −cog``; latitude
  and longitude are mapped by the azimuthal equidistant projection about the origin
  (WGS-84 geodesic distance and azimuth, with pyproj);
* own ship → the USV–HROV pair: the HROV starts at the origin at depth
  :data:`HROV_DEPTH`, follows the own ship's waypoints (the origin is prepended when
  the first waypoint is elsewhere; without waypoints the schema's own default, a
  10 km leg along ``cog``)
  at the own ship's ``sog``; the USV starts above it at rest; the own ship's
  dimensions are not used (the pair's are the model's);
* target ship → obstacle: initial position, ``sog`` (knots → m/s), ``cog``, length
  and width (beam); the schema has no draft, so :data:`DRAFT`;
* the run: :data:`DURATION` s at :data:`DT` s (the paper's); a sweep's own values
  replace them.

Fields without a counterpart (target waypoints and heading, the environment, the
start time, navigational status, unknown extras …) are named in one warning line.
"""

from __future__ import annotations

import json
import math
import os
import sys
import uuid
from typing import Any, TextIO

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.scenario import parse_scenario
from ttavo_jax.config.scenario_text import dumps_scenario
from ttavo_jax.sim.spec import DEFAULT_MAX_OBSTACLES, ScenarioSpec

INSTALL = "pip install 'ttavo_jax[maritime]' (or: pip install maritime-schema)"
KNOT = 1852.0 / 3600.0  # m/s
HROV_DEPTH = 15.0  # m
DRAFT = 2.0  # m, targets (the paper's deepest vessel)
DURATION, DT = 250.0, 0.1  # s
EXPORT_ORIGIN = (59.9, 10.7)  # deg (lat, lon) of the exported own ship's start
_NAMESPACE = uuid.UUID("6f1c9a52-3a4e-4b1e-9f0a-7d1e2b3c4d5e")  # exported ship ids


def _classes(ctx: str):
    """``(TrafficSituation, ValidationError)``, or a ConfigError telling how to
    install maritime-schema."""
    try:
        from maritime_schema.types.caga import TrafficSituation
        from pydantic import ValidationError
    except ImportError:
        raise ConfigError(
            ctx, "(file)", f"maritime-schema situations need the package: {INSTALL}"
        ) from None
    return TrafficSituation, ValidationError


def _wrap(deg: float) -> float:
    """Angle in (−180, 180]."""
    d = deg % 360.0
    return d - 360.0 if d > 180.0 else d


def _geod():
    from pyproj import Geod  # a dependency of maritime-schema

    return Geod(ellps="WGS84")


def _local(pos: Any, origin: tuple[float, float]) -> tuple[float, float]:
    """(x north, y west) m of a Position relative to ``origin`` (lat, lon): the
    azimuthal equidistant projection (WGS-84 geodesic distance and azimuth)."""
    az, _, dist = _geod().inv(origin[1], origin[0], pos.longitude, pos.latitude)
    a = math.radians(az)
    return dist * math.cos(a) + 0.0, -dist * math.sin(a) + 0.0


def _geo(x: float, y: float, origin: tuple[float, float]) -> dict[str, float]:
    """Inverse of :func:`_local`: a Position mapping."""
    az = math.degrees(math.atan2(-y, x))
    lon, lat, _ = _geod().fwd(origin[1], origin[0], az, math.hypot(x, y))
    return {"latitude": lat, "longitude": lon}


def _need(ctx: str, key: str, value: Any) -> Any:
    if value is None:
        raise ConfigError(ctx, key, "missing required key")
    return value


def _ignored(sit: Any) -> list[str]:
    """Dotted names (schema aliases) of the fields set but not mapped."""
    names = [f"{k}" for k in (sit.model_extra or {})]
    names += [k for k in ("startTime", "environment") if getattr(sit, _snake(k))]
    ships = [("ownShip", sit.own_ship)] + [
        (f"targetShips[{i}]", t) for i, t in enumerate(sit.target_ships or [])
    ]
    for pre, ship in ships:
        init = ship.initial
        if init is not None and init.nav_status is not None:
            names.append(f"{pre}.initial.navStatus")
        if pre != "ownShip":
            # the schema fills in a 10 km leg along cog when a ship has none
            if ship.waypoints and ship.waypoints != ship.generate_waypoints():
                names.append(f"{pre}.waypoints")
            if init is not None and init.heading is not None and init.cog is not None:
                if abs(_wrap(init.heading - init.cog)) > 1e-9:
                    names.append(f"{pre}.initial.heading")
        if pre == "ownShip":
            for j, w in enumerate(ship.waypoints or []):
                for key, value in (("turnRadius", w.turn_radius), ("data", w.data)):
                    if value is not None:
                        names.append(f"{pre}.waypoints[{j}].{key}")
    return names


def _key(loc: tuple) -> str:
    """A pydantic error location as a key: ``targetShips[0].initial.sog`` (the
    names of Union members, e.g. ``TargetShip``, left out)."""
    key = ""
    for part in loc:
        if isinstance(part, int):
            key += f"[{part}]"
        elif not part[:1].isupper():
            key += ("." if key else "") + part
    return key


def _snake(alias: str) -> str:
    return "".join("_" + c.lower() if c.isupper() else c for c in alias)


def _own(ctx: str, own: Any) -> tuple[tuple[float, float], float, list]:
    """(origin lat/lon, speed m/s, route) of the own ship."""
    init = _need(ctx, "ownShip.initial", own.initial)
    pos = _need(ctx, "ownShip.initial.position", init.position)
    origin = (
        _need(ctx, "ownShip.initial.position.latitude", pos.latitude),
        _need(ctx, "ownShip.initial.position.longitude", pos.longitude),
    )
    speed = _need(ctx, "ownShip.initial.sog", init.sog) * KNOT
    route = [(0.0, 0.0)]
    for j, w in enumerate(own.waypoints or []):
        _need(ctx, f"ownShip.waypoints[{j}].position.latitude", w.position.latitude)
        _need(ctx, f"ownShip.waypoints[{j}].position.longitude", w.position.longitude)
        x, y = _local(w.position, origin)
        if j > 0 or math.hypot(x, y) > 1e-6:
            route.append((x, y))
    return origin, speed, route


def _target(ctx: str, i: int, ship: Any, origin) -> dict[str, Any]:
    """One ``[[obstacle]]`` mapping of a target ship."""
    pre = f"targetShips[{i}]"
    static = _need(ctx, f"{pre}.static", ship.static)
    init = _need(ctx, f"{pre}.initial", ship.initial)
    pos = _need(ctx, f"{pre}.initial.position", init.position)
    _need(ctx, f"{pre}.initial.position.latitude", pos.latitude)
    _need(ctx, f"{pre}.initial.position.longitude", pos.longitude)
    x, y = _local(pos, origin)
    return {
        "length": _need(ctx, f"{pre}.static.length", static.length),
        "beam": _need(ctx, f"{pre}.static.width", static.width),
        "draft": DRAFT,
        "speed": _need(ctx, f"{pre}.initial.sog", init.sog) * KNOT,
        "heading_deg": _wrap(-_need(ctx, f"{pre}.initial.cog", init.cog)),
        "position": [x, y, 0.0],
    }


def parse_situation(
    data: Any, file: str | os.PathLike = "<situation>",
    max_obstacles: int = DEFAULT_MAX_OBSTACLES,
) -> tuple[ScenarioSpec, list[str]]:  # fmt: skip
    """A parsed TrafficSituation JSON document → (scenario, ignored field names).

    Raises:
        ConfigError: not a valid TrafficSituation (the first schema error, by its
            field path), a field the mapping needs is missing, too many targets, or
            maritime-schema is not installed.
    """
    ctx = str(file)
    traffic_situation, validation_error = _classes(ctx)
    kit.table(ctx, "(document)", data)
    try:
        sit = traffic_situation.model_validate(data)
    except validation_error as err:
        first = err.errors()[0]
        key = _key(first["loc"]) or "(document)"
        raise ConfigError(ctx, key, first["msg"]) from None
    except (TypeError, ValueError, AttributeError) as err:  # raised by the schema's
        # own waypoint generation, e.g. an initial state without cog
        raise ConfigError(
            ctx, "(document)", f"not a readable TrafficSituation ({err})"
        ) from None
    origin, speed, route = _own(ctx, _need(ctx, "ownShip", sit.own_ship))
    targets = sit.target_ships or []
    obstacles = [_target(ctx, i, t, origin) for i, t in enumerate(targets)]
    doc = {
        "scenario": {"duration": DURATION, "dt": DT},
        "usv": {"position": [0.0, 0.0, 0.0]},
        "hrov": {
            "position": [0.0, 0.0, -HROV_DEPTH],
            "route": [list(w) for w in route],
            "speed": speed,
        },
        "obstacle": obstacles,
    }
    return parse_scenario(doc, ctx, max_obstacles), _ignored(sit)


def load_situation(
    path: str | os.PathLike,
    max_obstacles: int = DEFAULT_MAX_OBSTACLES,
    warn: TextIO | None = None,
) -> ScenarioSpec:
    """Read a maritime-schema TrafficSituation JSON file as a scenario; the fields
    it ignores go to ``warn`` (default stderr) as one line ``warning: FILE: ignored …``.

    Raises:
        ConfigError: unreadable file, not JSON, or :func:`parse_situation`'s errors.
    """
    ctx = str(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as err:
        raise ConfigError(ctx, "(file)", err.strerror or str(err)) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(
            ctx, "(document)", f"not JSON: {err.msg} (line {err.lineno})"
        ) from None
    spec, ignored = parse_situation(data, ctx, max_obstacles)
    if ignored:
        print(
            f"warning: {ctx}: ignored (no counterpart in a scenario): "
            + ", ".join(ignored),
            file=warn or sys.stderr,
        )
    return spec


def dumps_situation(spec: ScenarioSpec, title: str = "ttavo scenario") -> str:
    """The scenario as maritime-schema TrafficSituation JSON text.

    The own ship is the HROV (start, route, speed), placed at :data:`EXPORT_ORIGIN`;
    targets keep position, course, speed, length and width. What the schema cannot
    hold (HROV depth, USV start, drafts, current, noise, planner and parameters) is
    listed in ``description``; :func:`parse_situation` of the text gives back the
    positions, courses, speeds, sizes and route (to rounding).

    Raises:
        ConfigError: maritime-schema is not installed.
    """
    traffic_situation, _ = _classes("--format maritime-schema")
    x0, y0 = spec.route[0]
    rel = [(x - x0, y - y0) for x, y in spec.route]
    if len(rel) > 1:
        course = -math.degrees(math.atan2(rel[1][1], rel[1][0])) % 360.0
    else:
        course = 0.0

    def ship(name: str, pos, sog: float, cog: float, dims=None) -> dict[str, Any]:
        static = {"id": str(uuid.uuid5(_NAMESPACE, name)), "name": name}
        if dims:
            static |= {"length": dims[0], "width": dims[1]}
        initial = {"position": pos, "sog": sog / KNOT, "cog": cog, "heading": cog}
        return {"static": static, "initial": initial}

    own = ship("USV-HROV pair", _geo(0.0, 0.0, EXPORT_ORIGIN), spec.hrov_speed, course)
    own["waypoints"] = [{"position": _geo(x, y, EXPORT_ORIGIN)} for x, y in rel]
    targets = [
        ship(
            f"target {i + 1}",
            _geo(o.position[0] - x0, o.position[1] - y0, EXPORT_ORIGIN),
            o.speed,
            -o.heading_deg % 360.0,
            (o.length, o.beam),
        )
        for i, o in enumerate(spec.obstacles)
    ]
    rest = dumps_scenario(spec.replace(obstacles=()))
    doc = {
        "title": title,
        "description": "Exported by ttavo_jax; the scenario file without its "
        "obstacles (what the schema cannot hold):\n" + rest,
        "ownShip": own,
        "targetShips": targets,
    }
    sit = traffic_situation.model_validate(doc)
    return sit.model_dump_json(by_alias=True, exclude_none=True, indent=2) + "\n"
