"""``ttavo paper`` and the workflow it calls (:mod:`ttavo_jax.studies.run.paper`)."""

from __future__ import annotations

import json

import pytest
from cli_data import run_cli


@pytest.mark.slow
def test_paper_command(tmp_path, capsys):
    """The full 250 s paper scenario, four runs (≈ 1 min on 2 CPU cores)."""
    out = tmp_path / "paper"
    code, stdout, err = run_cli(capsys, "paper", "--out", out)
    assert code == 0, err
    expected = {
        "summary.json", "table.md", "fig5b_trajectories_tta-vo.png",
        "fig5b_trajectories_tta-vo_ext.png", "fig5b_trajectories_planar-vo.png",
        "fig5b_trajectories_basic-vo.png", "fig6a_tether_length.png",
        "fig6b_boundary_distance.png", "fig6b_boundary_distance_ext.png",
        "fig7_ablation.png", "failure_mechanisms.png", "failure_mechanisms_ext.png",
        "traj_basic-vo.npz", "traj_planar-vo.npz", "traj_tta-vo.npz",
        "traj_tta-vo_ext.npz",
    }  # fmt: skip
    assert expected <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    runs = summary["runs"]
    assert set(runs) == {"basic-vo", "planar-vo", "tta-vo", "tta-vo+ext"}
    tta = runs["tta-vo"]
    # docs/method.md §4: the literal method fails in the paper scenario (a result, not a bug)
    assert tta["d_bd_min_per_obstacle"][0] == pytest.approx(-13.6, abs=0.3)
    assert tta["m_tet_min"] == pytest.approx(-99.0, abs=3.0)
    assert 1150 <= tta["emergency_steps"] <= 1300
    assert not any(r["safe"] for r in runs.values())
    assert runs["tta-vo+ext"]["params"]["emergency"] == "max-clearance"
    assert runs["planar-vo"]["tether_length_max"] == pytest.approx(22.5)
    for name in ("paper tta-vo (Gazebo)", "ours tta-vo", "ours basic-vo"):
        assert name in stdout
    assert "| 2.20 | 3.40 | 1.90 |" in stdout  # the paper's row
    assert summary["dtype"] == "float32"
    assert summary["provenance"]["ttavo_jax"] and "xla_flags" in summary["provenance"]
    assert (out / "table.md").read_text().strip() in stdout


def test_paper_out_not_a_directory(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    code, _, err = run_cli(capsys, "paper", "--out", target)
    assert code == 2
    assert err == f"error: {target}: --out: exists and is not a directory\n"
