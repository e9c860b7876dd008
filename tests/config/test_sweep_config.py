"""The sweep file schema: the built-in default, products and labels, every malformed
input a one-line ConfigError naming the key, size limits before anything is written."""

from __future__ import annotations

import dataclasses

import pytest
from sweep_data import ROOT, cli_main, tiny

import ttavo_jax
import ttavo_jax._version
from ttavo_jax.config import sweep as sweep_config
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.sweep import default_text, load_sweep, parse_sweep
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES

DEFAULT_LABELS = [
    "tta-vo",
    "planar-vo",
    "basic-vo",
    "tta-vo+all",
    "tta-vo+domain-risk",
    "tta-vo+max-clearance",
    "tta-vo+soft-tether",
    "tta-vo+recovery-guard",
    "tta-vo+weight_speed=0.5",
]


def test_builtin_default_sweep():
    sw = load_sweep(None)
    assert sw.source == "<default sweep>" and sw.name == "default"
    assert sw.scenarios >= 1000 and sw.generator.encounter == ENCOUNTER_TYPES
    assert [p.label for p in sw.points] == DEFAULT_LABELS
    assert len(sw.groups()) == 8  # weight_speed is traced: it shares tta-vo's group
    assert sw.points[0].file_params() == {}
    # builtin:default names the same sweep; the text is package data, stored once.
    assert load_sweep("builtin:default").config_hash == sw.config_hash
    assert not (ROOT / "sweeps" / "default.toml").exists()
    assert "[sweep]" in default_text()


def test_example_sweep_files_are_valid():
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        text = path.read_text()
        if text.lstrip().startswith("[tune]") or "\n[tune]" in text:
            continue  # a tuning configuration (ttavo tune), not a sweep file
        sw = load_sweep(path)
        assert sw.points, path


def test_grid_products_labels_and_params_file(tmp_path):
    params = tmp_path / "p.toml"
    params.write_text("[params]\nhorizon = 10.0\nrelease_threshold = 0.85\n")
    path = tiny(
        tmp_path,
        """
        [[grid]]
        planner = ["tta-vo", "planar-vo"]
        release_threshold = [0.8, 0.9]
        [[grid]]
        label = "guarded"
        recovery_guard = true
        """,
    )
    sw = load_sweep(path, params)
    assert len(sw.points) == 5
    assert [p.values["release_threshold"] for p in sw.points[:4]] == [
        0.8,
        0.9,
        0.8,
        0.9,
    ]
    assert all(p.values["horizon"] == 10.0 for p in sw.points)  # from --params
    assert sw.points[4].values["release_threshold"] == 0.85
    assert sw.points[4].label == "guarded"
    assert sw.points[0].label == "tta-vo+release_threshold=0.8"
    assert set(sw.swept) == {"planner", "release_threshold", "recovery_guard"}
    assert sw.points[4].file_params()["recovery_guard"] is True


def test_a_point_repeated_under_its_own_label_runs_once(tmp_path):
    path = tiny(
        tmp_path,
        """
        [[grid]]
        release_threshold = [0.8, 0.9]
        [[grid]]
        release_threshold = 0.9
        """,
    )
    assert [p.label for p in load_sweep(path).points] == [
        "tta-vo+release_threshold=0.8",
        "tta-vo",
    ]


def test_the_config_hash_includes_the_package_version(monkeypatch):
    sw = load_sweep(ROOT / "sweeps" / "smoke.toml")
    assert sw.canonical()["ttavo_jax"] == ttavo_jax.__version__
    before = sw.config_hash
    monkeypatch.setattr(ttavo_jax._version, "__version__", "99.0.0")
    assert sw.canonical()["ttavo_jax"] == "99.0.0" and sw.config_hash != before


HEAD = "[sweep]\nscenarios = 2\nduration = 1.0\ndt = 0.1\n"
BAD_CASES = [
    ("[sweep]\nduration = 1.0\ndt = 0.1\n", "sweep.scenarios", "missing"),
    (
        '[sweep]\nscenarios = "ten"\nduration = 1.0\ndt = 0.1\n',
        "sweep.scenarios",
        "integer",
    ),
    (HEAD + "colour = 1\n", "sweep.colour", "unknown"),
    ("[sweep]\nscenarios = 2\nduration = 1.0\ndt = 0.0\n", "sweep.dt", "> 0"),
    (HEAD + "dtype = 'float16'\n", "sweep.dtype", "float32"),
    (HEAD + "chunk_size = 0\n", "sweep.chunk_size", "≥ 1"),
    (
        HEAD + "[generator]\nlength = [30.0, 4.0]\n",
        "generator.length",
        "low 30 > high 4",
    ),
    (HEAD + "[generator]\ndraft = [1.0, -1.0]\n", "generator.draft[1]", "> 0"),
    (HEAD + "[generator]\nencounter = 'sideways'\n", "generator.encounter", "head-on"),
    (HEAD + "[generator]\nvessels = [0, 2]\n", "generator.vessels[0]", "≥ 1"),
    (HEAD + "[generator]\nwind = 3\n", "generator.wind", "unknown"),
    (HEAD + "[grid]\nrelease_treshold = 0.8\n", "grid.release_treshold", "unknown"),
    (
        HEAD + "[grid]\nrelease_threshold = [0.9, 1.5]\n",
        "grid.release_threshold[1]",
        "(0, 1]",
    ),
    (
        HEAD + "[[grid]]\nplanner = 'fast-vo'\n[[grid]]\nhorizon=[]\n",
        "grid[0].planner",
        "tta-vo",
    ),
    (HEAD + "[params]\nspeed_min = 2.0\n", "params.speed_min", "speed_max"),
    (
        HEAD + "[params]\ntether_length_nominal = 10.0\n",
        "params.tether_length_nominal",
        "depth",
    ),  # fmt: skip
    (HEAD + "[grid]\nheading_side = 'port'\n", "grid.heading_side", "starboard"),
    (HEAD + "[params]\nrecovery_guard = 1\n", "params.recovery_guard", "boolean"),
    (HEAD + "[surprise]\n", "surprise", "unknown"),
    ("[sweep\nscenarios = 2\n", "(toml syntax)", ""),
    # Issue 11: duplicate labels, empty grid tables, sizes and run lengths.
    (
        HEAD + "[[grid]]\nlabel = 'a'\nplanner = 'tta-vo'\n"
        "[[grid]]\nlabel = 'a'\nplanner = 'basic-vo'\n",
        "grid[1].label",
        "point label 'a' is also point 0's (grid[0])",
    ),
    (
        HEAD + "[[grid]]\nlabel = 'a'\nplanner = 'basic-vo'\n"
        "[[grid]]\nlabel = 'b'\nplanner = 'basic-vo'\n",
        "grid[1].label",
        "has the same settings as point 0 'a'",
    ),
    (
        HEAD + "[[grid]]\nplanner = 'basic-vo'\n[[grid]]\n",
        "grid[1]",
        "empty grid table",
    ),
    (HEAD + "[grid]\n", "grid", "empty grid table"),
    (HEAD + "chunk_size = 1_000_000_000_000\n", "sweep.chunk_size", "≤ 2,147,483,647"),
    (
        "[sweep]\nscenarios = 1_000_000_000_000_000\nduration = 1.0\ndt = 0.1\n",
        "sweep.scenarios",
        "≤ 2,147,483,647",
    ),
    (
        "[sweep]\nscenarios = 2_000_000_000\nduration = 1.0\ndt = 0.1\n"
        "[grid]\nplanner = ['tta-vo', 'basic-vo']\n",
        "sweep.scenarios",
        "4,000,000,000 runs, more than the limit",
    ),
    ("[sweep]\nscenarios = 2\nduration = 1e9\ndt = 0.1\n", "sweep.duration", "steps"),
    ("[sweep]\nscenarios = 2\nduration = 0.01\ndt = 0.1\n", "sweep.duration", "≥ dt"),
    (HEAD + "seed = 4294967296\n", "sweep.seed", "2**32"),
]


@pytest.mark.parametrize("text,key,fragment", BAD_CASES, ids=[c[1] for c in BAD_CASES])
def test_malformed_sweep_files_exit_2_naming_the_key(
    tmp_path, capsys, text, key, fragment
):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert cli_main([str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"error: {path}: {key}: "), err
    assert fragment in err, err
    assert not (tmp_path / "out").exists()


def test_memory_estimate_refuses_what_the_machine_cannot_hold(tmp_path):
    sw = load_sweep(ROOT / "sweeps" / "smoke.toml")
    est = sweep_config.memory_estimate(sw)
    assert 0 < est["chunk"] < 2**30 and 0 < est["host"] < 2**30
    sweep_config.check_memory(sw)  # fits this machine
    wide = dataclasses.replace(sw, chunk_size=4096, capacity=4096)
    chunk = sweep_config.memory_estimate(wide)["chunk"]
    with pytest.raises(ConfigError, match="sweep.chunk_size: one chunk of 4,096 runs"):
        sweep_config.check_memory(wide, available=chunk // 2)
    with pytest.raises(ConfigError, match="sweep.scenarios: 8 scenarios × 3 point"):
        sweep_config.check_memory(sw, available=est["host"] // 2)
    big = dataclasses.replace(sw, scenarios=10**9)
    with pytest.raises(ConfigError, match=r"sweep.scenarios: 1,000,000,000 scenarios"):
        sweep_config.check_memory(big)
    huge_chunk = dataclasses.replace(sw, chunk_size=10**9, capacity=10**9)
    with pytest.raises(ConfigError, match="more than this machine's"):
        sweep_config.check_memory(huge_chunk)
    assert sweep_config.physical_memory() > 2**28


def test_parse_sweep_defaults_and_errors():
    sw = parse_sweep({"sweep": {"scenarios": 1, "duration": 1.0, "dt": 0.1}})
    assert [p.label for p in sw.points] == ["tta-vo"] and sw.chunk_size == 256
    assert sw.capacity == 256 and sw.dtype == "float32" and sw.n_steps == 10
    with pytest.raises(ConfigError, match="<sweep>: grid: must be a table"):
        parse_sweep({"sweep": {"scenarios": 1, "duration": 1.0, "dt": 0.1}, "grid": 3})
    assert sw.point_index("tta-vo") == 0 and sw.point_index("0") == 0
    with pytest.raises(ConfigError, match="--point: no point labelled 'x'"):
        sw.point_index("x")
