"""maritime-schema traffic situations: import, export, sweeps over situation files.

trafficgen (DNV's generator) needs flask, folium and global-land-mask, so these
situations are hand-written JSON following the maritime-schema TrafficSituation
schema (camelCase aliases, lat/lon positions, knots, nautical degrees).
"""

import json
import math
import sys

import pytest

from ttavo_jax import cli
from ttavo_jax.config import maritime
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.scenario_arg import load_scenario_arg

pytest.importorskip("maritime_schema")

LAT0, LON0 = 63.43, 10.39


def geo(north: float, east: float) -> dict:
    """lat/lon of a point north/east metres from (LAT0, LON0) (geodesic)."""
    from pyproj import Geod

    az = math.degrees(math.atan2(east, north))
    lon, lat, _ = Geod(ellps="WGS84").fwd(LON0, LAT0, az, math.hypot(north, east))
    return {"latitude": lat, "longitude": lon}


def ship(n, north, east, sog_kn, cog, length=6.0, width=2.5, **extra):
    initial = {"position": geo(north, east), "sog": sog_kn, "cog": cog}
    initial |= extra
    return {
        "static": {"id": f"00000000-0000-4000-8000-{n:012d}", "length": length,
                   "width": width},
        "initial": initial,
    }  # fmt: skip


def situation(targets, **top) -> dict:
    own = ship(0, 0.0, 0.0, 1.2 / maritime.KNOT, 0.0)
    own["waypoints"] = [{"position": geo(0.0, 0.0)}, {"position": geo(300.0, 0.0)}]
    return {"title": "t", "ownShip": own, "targetShips": targets} | top


def write(path, doc) -> str:
    path.write_text(json.dumps(doc, indent=1))
    return str(path)


CROSSING = [ship(1, 90.0, 80.0, 1.0 / maritime.KNOT, 270.0)]  # from starboard


def test_import_maps_frame_ships_and_route(tmp_path, capsys):
    spec = load_scenario_arg(write(tmp_path / "s.json", situation(CROSSING)))
    assert capsys.readouterr().err == ""  # nothing ignored
    assert spec.hrov_position == (0.0, 0.0, -maritime.HROV_DEPTH)
    assert spec.route[0] == (0.0, 0.0)
    assert spec.route[1] == pytest.approx((300.0, 0.0), abs=1e-6)  # x north
    assert spec.hrov_speed == pytest.approx(1.2)
    (o,) = spec.obstacles
    assert o.position == pytest.approx((90.0, -80.0, 0.0), abs=1e-6)  # y west
    assert o.heading_deg == pytest.approx(90.0)  # cog 270 (west) → +y
    assert o.speed == pytest.approx(1.0)
    assert (o.length, o.beam, o.draft) == (6.0, 2.5, maritime.DRAFT)
    assert (spec.duration, spec.dt) == (maritime.DURATION, maritime.DT)


def test_unsupported_fields_named_in_one_warning_line(tmp_path, capsys):
    target = ship(1, 90.0, 80.0, 2.0, 270.0, heading=260.0, navStatus="Moored")
    target["waypoints"] = [{"position": geo(90.0, -100.0)}]
    doc = situation([target], environment={"windSpeed": 4.0}, extraThing=1)
    load_scenario_arg(write(tmp_path / "w.json", doc))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("warning: ")
    for name in (
        "extraThing",
        "environment",
        "targetShips[0].waypoints",
        "targetShips[0].initial.heading",
        "targetShips[0].initial.navStatus",
    ):
        assert name in err  # fmt: skip


def test_without_waypoints_route_follows_cog(tmp_path):
    doc = situation(CROSSING)
    del doc["ownShip"]["waypoints"]
    doc["ownShip"]["initial"]["cog"] = 90.0  # east = −y
    spec = load_scenario_arg(write(tmp_path / "c.json", doc))
    (x, y) = spec.route[1]  # the schema's default leg: 10 km geodesic along cog
    assert y == pytest.approx(-10000.0, abs=1e-6) and abs(x) < 1e-6


@pytest.mark.parametrize(
    "edit, key, message",
    [
        (lambda d: d["targetShips"][0]["initial"].update(sog=-1.0),
         "targetShips[0].initial.sog", "greater than or equal"),
        (lambda d: d["targetShips"][0]["initial"].pop("cog"),
         "(document)", "not a readable TrafficSituation"),
        (lambda d: (d["targetShips"][0].update(waypoints=[{"position": geo(0, 0)}]),
                    d["targetShips"][0]["initial"].pop("cog")),
         "targetShips[0].initial.cog", "missing required key"),
        (lambda d: d["targetShips"][0]["static"].pop("length"),
         "targetShips[0].static.length", "missing required key"),
        (lambda d: d["ownShip"].pop("initial"), "ownShip.initial", "missing"),
        (lambda d: d.update(targetShips=CROSSING * 9), "obstacle", "slot limit"),
    ],
)  # fmt: skip
def test_bad_situations_are_config_errors(tmp_path, edit, key, message):
    doc = situation(json.loads(json.dumps(CROSSING)))
    edit(doc)
    path = write(tmp_path / "bad.json", doc)
    with pytest.raises(ConfigError) as err:
        load_scenario_arg(path)
    assert err.value.file == path and err.value.key == key
    assert message in err.value.message


def test_not_json_and_missing_file_via_cli(tmp_path, capsys):
    bad = tmp_path / "x.json"
    bad.write_text("{ not json")
    assert cli.main(["simulate", str(bad)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {bad}: (document): not JSON")
    assert cli.main(["simulate", str(tmp_path / "none.json")]) == 2
    assert "(file)" in capsys.readouterr().err


def test_missing_package_is_one_line_config_error(tmp_path, monkeypatch):
    path = write(tmp_path / "s.json", situation(CROSSING))
    monkeypatch.setitem(sys.modules, "maritime_schema.types.caga", None)
    with pytest.raises(ConfigError, match=r"pip install 'ttavo_jax\[maritime\]'"):
        load_scenario_arg(path)


def test_export_import_round_trip():
    spec = load_scenario_arg("builtin:imazu-19")
    back, ignored = maritime.parse_situation(json.loads(maritime.dumps_situation(spec)))
    assert ignored == []
    assert back.hrov_speed == pytest.approx(spec.hrov_speed, abs=1e-9)
    assert len(back.route) == len(spec.route)
    for a, b in zip(spec.route, back.route, strict=True):
        assert b == pytest.approx(a, abs=1e-6)
    for a, b in zip(spec.obstacles, back.obstacles, strict=True):
        assert b.position == pytest.approx(a.position, abs=1e-6)
        assert b.heading_deg == pytest.approx(a.heading_deg, abs=1e-9)
        assert b.speed == pytest.approx(a.speed, abs=1e-9)
        assert (b.length, b.beam) == (a.length, a.beam)


@pytest.mark.slow
def test_simulate_situation_file(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(maritime, "DURATION", 3.0)  # a short run of the same file
    path = write(tmp_path / "s.json", situation(CROSSING))
    out = tmp_path / "s.npz"
    assert cli.main(["simulate", path, "--out", str(out), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert out.exists() and record["scenario"] == path
    assert record["metrics"]["steps"] == 30


SWEEP = """
[sweep]
situations = "sit/*.json"
duration = 1.0
dt = 0.1
chunk_size = 4

[params]
heading_samples = 12
speed_samples = 3
boundary_samples = 12
depth_layers = 2
"""


@pytest.mark.slow
def test_sweep_over_situation_files_and_export(tmp_path, capsys):
    (tmp_path / "sit").mkdir()
    write(tmp_path / "sit" / "a.json", situation(CROSSING))
    head_on = [ship(2, 150.0, 0.0, 1.0 / maritime.KNOT, 180.0, 12.0, 7.0)]
    write(tmp_path / "sit" / "b.json", situation(head_on))
    (tmp_path / "s.toml").write_text(SWEEP)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(tmp_path / "s.toml"), "--out", str(out),
                     "--no-progress"]) == 0  # fmt: skip
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 2  # one point × the two files
    capsys.readouterr()
    assert cli.main(["sweep", str(tmp_path / "s.toml"), "--export", "1",
                     "--format", "maritime-schema"]) == 0  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    back, _ = maritime.parse_situation(doc)
    (o,) = back.obstacles
    assert o.position == pytest.approx((150.0, 0.0, 0.0), abs=1e-6)
    assert o.heading_deg == pytest.approx(180.0) and o.length == 12.0


def test_format_only_with_export(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SWEEP.replace("sit/*.json", "builtin:imazu"))
    argv = ["sweep", str(tmp_path / "s.toml"), "--format", "maritime-schema"]
    assert cli.main(argv) == 2
    assert capsys.readouterr().err == (
        "error: command line: --format: only with --export\n"
    )


def test_sweep_situations_errors(tmp_path):
    from ttavo_jax.config.sweep import load_sweep

    (tmp_path / "s.toml").write_text(SWEEP)
    with pytest.raises(ConfigError, match=r"sweep.situations: no file matches"):
        load_sweep(tmp_path / "s.toml")
    (tmp_path / "sit").mkdir()
    write(tmp_path / "sit" / "a.json", situation(CROSSING))
    (tmp_path / "t.toml").write_text(SWEEP.replace("[sweep]", "[sweep]\nscenarios = 3"))
    with pytest.raises(ConfigError, match=r"sweep.scenarios: 3 given, but .* has 1"):
        load_sweep(tmp_path / "t.toml")
