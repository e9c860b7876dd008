"""Sweeps over fixed encounter sets: studies/sweep/sets.py and set_figures.py."""

import csv
import tomllib
import types

import jax
import numpy as np
import pytest
from matplotlib.figure import Figure

from ttavo_jax.config.sweep import parse_sweep
from ttavo_jax.sim import encounters
from ttavo_jax.studies.sweep import set_figures as figures_sets
from ttavo_jax.studies.sweep import sets
from ttavo_jax.studies.sweep.engine import generate_scenarios

SWEEP = """
[sweep]
situations = "builtin:imazu"
duration = 150.0
dt = 0.1

[[grid]]
planner = ["tta-vo", "basic-vo"]
"""


@pytest.fixture(scope="module")
def sweep():
    return parse_sweep(tomllib.loads(SWEEP), "<imazu test>")


def test_imazu_sweep_is_22_fixed_encounters(sweep):
    assert sweep.scenarios == 22 and [n for n, _ in sweep.situations][0] == "imazu-01"
    assert "situations" in sweep.canonical()  # the set enters the hash
    plain = parse_sweep(
        tomllib.loads(SWEEP.replace('situations = "builtin:imazu"', "scenarios = 22")),
        "<plain>",
    )
    assert "situations" not in plain.canonical() and plain.situations == ()


def test_batch_has_the_generators_structure(sweep):
    scen, info = generate_scenarios(sweep, [0, 11, 21])
    ref = encounters.generate_batch(
        sweep.generator, 0, [0, 1, 2], 150.0, 0.1, sweep.dtype
    )
    for mine, theirs in zip((scen, info), ref, strict=True):
        a, ta = jax.tree.flatten(mine)
        b, tb = jax.tree.flatten(theirs)
        assert ta == tb
        for x, y in zip(a, b, strict=True):
            assert np.shape(x) == np.shape(y) and np.asarray(x).dtype == y.dtype
    # imazu-12: head-on, then two crossings from starboard, all at CPA 75 s, DCPA 0
    names = encounters.type_names(info.vessel_type[1])
    assert names == ["head-on", "crossing-starboard", "crossing-starboard"]
    np.testing.assert_allclose(info.cpa_time[1], 75.0, rtol=1e-6)
    np.testing.assert_allclose(info.miss_distance[1], 0.0, atol=1e-4)
    assert int(info.n_vessels[0]) == 1 and np.isnan(info.length[0, 1:]).all()


@pytest.mark.parametrize(
    "rel, own, target, kind",
    [
        ((50.0, 0.0), 0.0, 180.0, encounters.HEAD_ON),
        ((50.0, -20.0), 0.0, 90.0, encounters.CROSSING_STARBOARD),
        ((50.0, 20.0), 0.0, -90.0, encounters.CROSSING_PORT),
        ((30.0, 0.0), 0.0, 0.0, encounters.OVERTAKING),
        ((-30.0, 2.0), 0.0, 5.0, encounters.OVERTAKEN),
    ],
)
def test_encounter_type_sectors(rel, own, target, kind):
    assert sets.encounter_type(rel, own, target) == kind


def test_table_one_row_per_situation_one_column_per_point(sweep, tmp_path):
    path = tmp_path / "results.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, ["point", "scenario", "safe", "d_bd_min", "avoidability"])
        w.writeheader()
        for p in range(2):
            for s in range(22):
                w.writerow(
                    {"point": p, "scenario": s, "safe": int(s == 3 and p == 0),
                     "d_bd_min": 0.5 - p, "avoidability": "avoidable"}
                )  # fmt: skip
    lines = figures_sets.situation_table(sweep, path).splitlines()
    assert lines[0] == "| situation | targets | tta-vo | basic-vo | avoidability |"
    assert len(lines) == 2 + 22 + 1
    assert lines[2 + 3] == "| imazu-04 | CR-P | safe 0.50 | unsafe -0.50 | avoidable |"
    assert lines[-1] == "| **safe** |  | **1/22** | **0/22** |  |"


def test_small_multiples_one_panel_per_situation():
    k, n = 5, 2
    traj = types.SimpleNamespace(
        p_usv=np.zeros((k, 3)), p_hrov=np.zeros((k, 3)), p_obs=np.ones((k, 8, 3))
    )
    runs = [
        {label: (traj, {"safe": label == "a", "d_bd_min_per_obstacle": [1.0] * n})
         for label in ("a", "b")}
        for _ in range(22)
    ]  # fmt: skip
    fig = figures_sets.small_multiples([f"s{i}" for i in range(22)], runs)
    assert isinstance(fig, Figure)
    titled = [ax for ax in fig.axes if ax.get_title()]
    assert len(titled) == 22 and titled[0].get_title() == "s0  ✓ ✗"
