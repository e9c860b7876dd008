"""End to end: ``ttavo avoid`` classes an unavoidable encounter with its proof."""

from __future__ import annotations

import json

import pytest

from ttavo_jax.cli.main import main

# A deep HROV with little spare tether and a wide vessel crossing over it early: the
# USV can neither get far enough from the HROV (the tether) nor out of the vessel's way.
UNAVOIDABLE = """
[scenario]
duration = 30.0
dt = 0.1
[usv]
position = [0.0, 0.0, 0.0]
[hrov]
position = [0.0, 0.0, -20.0]
route = [[0.0, 0.0], [400.0, 0.0]]
speed = 1.2
[[obstacle]]
length = 40.0
beam = 30.0
draft = 2.0
speed = 1.0
heading_deg = 90.0
position = [15.0, -40.0, 0.0]
[params]
tether_length_max = 23.0
"""


@pytest.mark.slow
def test_unavoidable_encounter_has_a_proof(tmp_path, capsys):
    path = tmp_path / "u.toml"
    path.write_text(UNAVOIDABLE)
    code = main(["avoid", str(path), "--json", "--out", str(tmp_path / "ref.npz")])
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    assert record["class"] == "unavoidable", record
    assert record["proof"]["argument"] in ("single-time", "propagated")
    assert record["proof"]["step"] is not None
    # The best maneuver it could find is indeed unsafe (no contradiction).
    assert record["d_bd_min"] <= 0 or record["m_tet_min"] <= 0
