"""The tutorial of docs/planners.md runs as written.

* The page's planner code is the file examples/my_planner.py (the same lines), and it
  runs through ``ttavo simulate`` and the library path;
* examples/my_sweep.toml, cut to 4 short encounters, sweeps it beside tta-vo with
  avoidability on, with ``param_gain``, ``planner_error`` and ``limit_violations``
  columns and the report.
"""

from __future__ import annotations

import csv
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

import ttavo_jax as tj
from ttavo_jax.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "planners.md"


def _code_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, re.S)


def test_the_page_shows_the_example_file():
    blocks = _code_blocks(PAGE.read_text())
    planner_block = [b for b in blocks if "PLANNER = Planner(" in b]
    assert len(planner_block) == 1
    page = [ln for ln in planner_block[0].splitlines() if ln.strip()]
    source = (ROOT / "examples" / "my_planner.py").read_text().splitlines()
    # every non-blank line of the page appears in the file, in order
    lines = iter(ln for ln in source)
    for line in page:
        assert any(line == other for other in lines), line


def test_the_example_runs_from_the_library_and_the_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    ref = "examples/my_planner.py:PLANNER"
    sim = tj.load_scenario("builtin:paper", planner=ref, gain=0.5)
    assert float(sim.params.planner["gain"]) == 0.5
    traj, metrics = tj.simulate(sim)
    assert np.isfinite(metrics["m_tet_min"]) and metrics["steps"] == 2500
    assert np.all(traj.u_cmd <= 1.3 * (1 + 1e-5))
    code = main(["simulate", "builtin:paper", "--planner", ref, "--out",
                 str(tmp_path / "r.npz"), "--set", "gain=0.5", "--json"])  # fmt: skip
    assert code == 0, capsys.readouterr().err


@pytest.mark.slow
def test_the_tutorial_sweep(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    text = (ROOT / "examples" / "my_sweep.toml").read_text()
    data = tomllib.loads(text)
    assert data["sweep"]["scenarios"] == 200 and data["sweep"]["avoidability"]
    small = text.replace("scenarios = 200", "scenarios = 4").replace(
        "duration = 120.0", "duration = 30.0"
    )
    path = tmp_path / "my_sweep.toml"
    path.write_text(small)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 0
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 4
    assert {"param_gain", "planner_error", "limit_violations"} <= set(rows[0])
    gains = {r["param_gain"] for r in rows if r["planner"] != "tta-vo"}
    assert gains == {"0.3", "0.6"}
    assert all(r["planner_error"] == "" for r in rows)
    assert "avoidab" in (out / "report.md").read_text()
