"""``ttavo avoid``: class, JSON record, reference file and figure; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ttavo_jax.cli.main import main

SCENARIO = """
[scenario]
duration = 40.0
dt = 0.1
[usv]
position = [0.0, 0.0, 0.0]
[hrov]
position = [0.0, 0.0, -15.0]
route = [[0.0, 0.0], [400.0, 0.0]]
speed = 1.2
[[obstacle]]
length = 12.0
beam = 7.0
draft = 2.0
speed = 0.75
heading_deg = 180.0
position = [50.0, 0.0, 0.0]
"""

REQUIRED = (
    "t",
    "p_usv",
    "v_usv",
    "p_hrov",
    "v_hrov",
    "p_obs",
    "v_obs",
    "psi_obs",
    "obs_dims",
    "obs_active",
    "L_tet",
    "r_tether",
    "d_bd",
    "m_tet",
    "params",
)


@pytest.mark.slow
def test_avoid_json_reference_and_figure(tmp_path, capsys):
    path = tmp_path / "enc.toml"
    path.write_text(SCENARIO)
    out, fig = tmp_path / "ref.npz", tmp_path / "ref.png"
    code = main(["avoid", str(path), "--json", "--out", str(out), "--plot", str(fig)])
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    assert record["class"] == "avoidable"
    assert set(record) == {"class", "d_bd_min", "m_tet_min", "proof", "seconds"}
    with np.load(out) as f:
        assert set(REQUIRED) <= set(f.files)
        assert np.min(f["d_bd"]) == record["d_bd_min"]
        assert np.min(f["m_tet"]) == record["m_tet_min"]
        assert f["p_usv"].shape == (400, 3) and f["p_obs"].shape == (400, 1, 3)
    assert fig.stat().st_size > 0


def test_avoid_bad_input_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "enc.toml"
    path.write_text(SCENARIO.replace("beam = 7.0", "beam = -7.0"))
    assert main(["avoid", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "beam" in err[0]
    path.write_text(SCENARIO)
    assert main(["avoid", str(path), "--plot", str(tmp_path / "x.xyz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--plot" in err[0]
    assert not (tmp_path / "enc_reference.npz").exists()


@pytest.mark.slow
def test_bench_avoid_json(capsys):
    assert main(["bench", "--avoid", "2", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["encounters"] == 2 and record["benchmark"] == "avoidability"
    assert sum(record["classes"].values()) == 2
    assert record["total_s"] > 0 and "provenance" in record
