"""Imazu's 22 situations as built-in scenarios (ttavo_jax.config.imazu).

The geometry is checked independently of the builder: from the loaded scenario's
positions and velocities the test computes each target ship's closest approach to
the own ship (the HROV's nominal track) and classifies the encounter by COLREG
sectors, and compares both with the source's description.
"""

import math

import pytest

from ttavo_jax import cli
from ttavo_jax.config import imazu
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.scenario import builtin_scenarios
from ttavo_jax.config.scenario_arg import load_scenario_arg

# The source's situations (MarWaltz/TUD_RL, tud_rl/envs/_envs/MMG_Imazu.py): target
# courses in nautical degrees relative to the own ship's, and whether the target is
# the slow, overtaken one. Written out here again, not read from the module.
SOURCE = {
    1: [180],
    2: [270],
    3: ["slow 0"],
    4: [45],
    5: [180, -90],
    6: [-10, -45],
    7: ["slow 0", -45],
    8: [180, -90],
    9: [-30, -90],
    10: [-90, 15],
    11: [90, -30],
    12: [180, -45, -10],
    13: [180, 10, 45],
    14: [-10, -45, -90],
    15: ["slow 0", -45, -90],
    16: [45, 90, -90],
    17: ["slow 0", 10, -45],
    18: [-135, -15, -30],
    19: [15, -15, -135],
    20: ["slow 0", -15, -90],
    21: [-15, 15, -90],
    22: ["slow 0", -45, -90],
}
OWN_VELOCITY = (1.2, 0.0)  # m/s, the HROV along +x


def wrap(deg: float) -> float:
    """Angle in (−180, 180]."""
    d = math.fmod(deg, 360.0)
    d = d - 360.0 if d > 180.0 else d
    return d + 360.0 if d <= -180.0 else d


def expected_type(course) -> str:
    """The source's encounter type of a target: reciprocal course is head-on, the
    slow ship on the same course is overtaken, others cross from the side they
    come from (a course to port, i.e. negative, comes from starboard)."""
    if course == "slow 0":
        return "overtaking"
    c = wrap(course)
    if abs(c) == 180.0:
        return "head-on"
    return "crossing-starboard" if c < 0 else "crossing-port"


def classify(rel_pos, own_course, target_course) -> str:
    """COLREG sectors. Bearings are clockwise (nautical) from the bow; the scenario
    frame is counter-clockwise, so a nautical bearing is minus the math angle.

    head-on: course difference within 180 ± 6° and the target within ±6° of the bow;
    overtaking: the own ship more than 22.5° abaft the target's beam (Rule 13);
    crossing: otherwise, starboard or port by the target's bearing.
    """
    bearing = wrap(-(math.degrees(math.atan2(rel_pos[1], rel_pos[0])) - own_course))
    back = wrap(-(math.degrees(math.atan2(-rel_pos[1], -rel_pos[0])) - target_course))
    diff = abs(wrap(target_course - own_course))
    if diff > 174.0 and abs(bearing) < 6.0:
        return "head-on"
    if abs(back) > 112.5:
        return "overtaking"
    return "crossing-starboard" if bearing > 0 else "crossing-port"


def cpa(rel_pos, rel_vel):
    """(t_cpa s, d_cpa m) of a straight relative motion."""
    v2 = rel_vel[0] ** 2 + rel_vel[1] ** 2
    t = -(rel_pos[0] * rel_vel[0] + rel_pos[1] * rel_vel[1]) / v2
    d = math.hypot(rel_pos[0] + rel_vel[0] * t, rel_pos[1] + rel_vel[1] * t)
    return t, d


def test_22_builtins_listed_and_loadable(capsys):
    names = [f"imazu-{n:02d}" for n in range(1, 23)]
    assert set(names) <= set(builtin_scenarios())
    assert cli.main(["simulate", "--list"]) == 0
    listed = capsys.readouterr().out.split()
    assert all(f"builtin:{n}" in listed for n in names) and "builtin:paper" in listed
    with pytest.raises(ConfigError, match="no such built-in scenario"):
        load_scenario_arg("builtin:imazu-23")


@pytest.mark.parametrize("n", range(1, 23))
def test_geometry_matches_source(n):
    spec = load_scenario_arg(f"builtin:imazu-{n:02d}")
    own0 = spec.hrov_position[:2]
    assert spec.route[0] == own0 and spec.route[-1][1] == 0.0  # along +x
    assert spec.hrov_speed == pytest.approx(1.2) and spec.hrov_position[2] == -15.0
    assert len(spec.obstacles) == len(SOURCE[n])
    for course, ob in zip(SOURCE[n], spec.obstacles, strict=True):
        h = math.radians(ob.heading_deg)
        vel = (ob.speed * math.cos(h), ob.speed * math.sin(h))
        rel_pos = (ob.position[0] - own0[0], ob.position[1] - own0[1])
        rel_vel = (vel[0] - OWN_VELOCITY[0], vel[1] - OWN_VELOCITY[1])
        t, d = cpa(rel_pos, rel_vel)
        assert d < 1e-6, "Imazu's ships all meet at one point (DCPA 0)"
        assert 40.0 <= t <= 80.0
        ratio = 0.7 / 1.8 if course == "slow 0" else 1.0
        assert ob.speed == pytest.approx(ratio * 1.2)
        kind = classify(rel_pos, 0.0, ob.heading_deg)
        assert kind == expected_type(course), (n, course)
        assert (ob.length, ob.beam, ob.draft) == imazu.VESSELS[imazu.role(kind)]
        # the target does not start inside the own ship's hull circle
        assert math.hypot(*rel_pos) > ob.length / 2


def test_planner_and_module_table_agree():
    spec = imazu.situation_spec(12, planner="basic-vo")
    assert spec.planner == "basic-vo"
    assert [s["type"] for s in imazu.SITUATIONS[12]] == [
        "head-on",
        "crossing-starboard",
        "crossing-starboard",
    ]
    assert imazu.number("imazu-12") == 12 and imazu.number("paper") is None
