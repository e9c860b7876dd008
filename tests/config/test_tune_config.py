"""The tuning file (ttavo_jax.config.tune): the default, bad keys, transforms.

Fast: nothing here tunes or simulates.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from ttavo_jax import cli
from ttavo_jax.config import tune as tune_config
from ttavo_jax.config.kit import ConfigError

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_FILE = ROOT / "ttavo_jax" / "config" / "defaults" / "tune.toml"


def write(tmp_path: Path, text: str, name: str = "tune.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def strip(cfg: tune_config.TuneConfig) -> dict:
    """The fields that determine a run (not where it came from)."""
    return {k: v for k, v in vars(cfg).items() if k not in ("source", "text")}


def test_default_config_is_the_shipped_file():
    assert DEFAULT_FILE.read_text() == tune_config.default_text()
    assert not (ROOT / "sweeps" / "tune_default.toml").exists()  # defaults live once
    assert "SPEC" not in tune_config.default_text()
    a = tune_config.load_tune(None)
    b = tune_config.load_tune(DEFAULT_FILE)
    assert strip(a) == strip(b)
    assert a.text == b.text == tune_config.default_text()
    assert a.tune == (
        "weight_tracking",
        "weight_smoothness",
        "weight_speed",
        "release_threshold",
        "horizon",
    )
    assert a.config.planner == "tta-vo" and a.config.emergency == "stop"
    assert dict(a.start)["weight_speed"] == 0.0  # the paper's defaults
    assert {a.seed, a.validation_seed, a.test_seed} == {0, 1, 2}


def test_mapping_without_text_is_recorded_faithfully():
    """parse_tune without the source text records a TOML dump of the mapping (what
    tune.toml holds), and that dump parses back to the same configuration."""
    data = tomllib.loads(tune_config.default_text())
    data["tune"].update(steps=3, name="dumped")
    data["bounds"] = {"horizon": [3.0, 12.0]}
    cfg = tune_config.parse_tune(data, "<mapping>")
    again = tune_config.parse_tune(tomllib.loads(cfg.text), "<mapping>")
    assert strip(again) == strip(cfg)
    assert cfg.steps == 3 and dict(cfg.bounds) == {"horizon": (3.0, 12.0)}


BAD = [
    ("[tune]\nbogus = 1\n", "tune.bogus", "unknown key"),
    ('[tune]\nsteps = "x"\n', "tune.steps", "expected an integer"),
    ('[tune]\ntune = ["horizon", "risk_distance"]\n', "tune.tune[1]", "not tunable"),
    ('[tune]\ntune = ["horizon", "horizon"]\n', "tune.tune", "twice"),
    ("[tune]\nlearning_rate = -1.0\n", "tune.learning_rate", "must be > 0"),
    ("[tune]\nbatch_size = 100\n", "tune.train_scenarios", "fewer than batch_size"),
    ("[tune]\nseed = 1\n", "tune.test_seed", "must differ"),
    ('[tune]\noptimizer = "lbfgsb"\n', "tune.optimizer", "must be one of"),
    ("[tune]\nduration = nan\n", "tune.duration", "finite"),
    ("[params]\nhorizon = -1.0\n", "params.horizon", "must be > 0"),
    ("[params]\nbogus = 1.0\n", "params.bogus", "unknown"),
    ('[params]\nrisk_screening = "far"\n', "params.risk_screening", "one of"),
    ("[params]\ntether_length_nominal = 10.0\n", "params.tether_length_nominal", ""),
    ("[generator]\nlength = [5.0]\n", "generator.length", ""),
    ("[generator]\nwarp = 1\n", "generator.warp", "unknown key"),
    ("[bounds]\nrelease_rate = [0.1, 1.0]\n", "bounds.release_rate", "not in tune"),
    (
        '[tune]\ntune = ["horizon"]\n[bounds]\nhorizon = [10.0, 20.0]\n',
        "bounds.horizon",
        "must lie inside",
    ),
    ("[params]\nrelease_threshold = 0.4\n", "params.release_threshold", "bounds"),
    ("[temperatures]\ncost = 0.0\n", "temperatures.cost", "must be > 0"),
    ("[objective]\nfoo = 1.0\n", "objective.foo", "unknown key"),
    ("[objective]\ntether = -1.0\n", "objective.tether", "≥ 0"),
    ("[tune\n", "(toml syntax)", ""),
    ("stray = 1\n", "stray", "unknown key"),
    # Sizes are refused before anything is allocated.
    ("[tune]\ntest_scenarios = 1000000000000000\n", "tune.test_scenarios", "≤"),
    ("[tune]\nsteps = 1000000000000\n", "tune.steps", "≤"),
    ("[tune]\nduration = 1e9\n", "tune.duration", "more than the limit"),
]


@pytest.mark.parametrize("text,key,fragment", BAD, ids=[b[1] for b in BAD])
def test_bad_config_one_line_error(tmp_path, capsys, text, key, fragment):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        tune_config.load_tune(path)
    err = info.value
    assert (err.file, err.key) == (str(path), key)
    assert fragment in err.message
    assert cli.main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    out = capsys.readouterr()
    assert out.err.startswith(f"error: {path}: {key}: ")
    assert out.err.count("\n") == 1 and "Traceback" not in out.err
    assert not (tmp_path / "o").exists()


def test_missing_file_and_cli_dispatch(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert cli.main(["tune", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {missing}: (file): file not found\n"


def test_subprocess_error_has_no_traceback(tmp_path):
    bad = write(tmp_path, "[tune]\nsteps = -3\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "ttavo_jax.cli", "tune", str(bad)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr == f"error: {bad}: tune.steps: must be ≥ 0, got -3\n"
    assert proc.stdout == ""


def test_resume_and_overwrite_exclude_each_other(tmp_path, capsys):
    code = cli.main(["tune", "--out", str(tmp_path / "o"), "--resume", "--overwrite"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: command line: ")
    assert err.count("\n") == 1 and "not allowed with" in err
    assert not (tmp_path / "o").exists()


def test_transforms_round_trip_and_stay_in_range():
    t = tune_config.make_transforms(
        ["weight_tracking", "weight_speed", "release_threshold", "horizon"],
        {
            "weight_tracking": 0.8,
            "weight_speed": 0.0,
            "release_threshold": 0.9,
            "horizon": 8.5,
        },
        {"horizon": (3.0, 12.0)},
    )
    kinds = [x.kind for x in t]
    assert kinds == ["log", "log", "interval", "interval"]
    assert t[1].start == tune_config.ZERO_START  # a zero start cannot be log-scaled
    with jax.enable_x64(True):
        for x in t:
            v = float(x.value(jnp.asarray(x.raw0(), jnp.float64)))
            assert v == pytest.approx(x.start, rel=1e-12)
            for raw in (-50.0, 50.0):
                v = float(x.value(jnp.asarray(raw, jnp.float64)))
                if x.kind == "log":
                    assert v >= 0
                else:
                    assert x.low <= v <= x.high
    assert (t[3].low, t[3].high) == (3.0, 12.0)
    assert (t[2].low, t[2].high) == tune_config.TUNABLE["release_threshold"]


def test_config_is_frozen_and_hashable_parts_compare():
    cfg = tune_config.load_tune(None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.steps = 3  # type: ignore[misc]
    assert cfg.n_steps == 600 and cfg.transforms() == cfg.transforms()
