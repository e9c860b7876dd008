"""Tuning on avoidable encounters only (``[tune] encounters = "avoidable"``)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ttavo_jax.avoid.classify import classify
from ttavo_jax.config.kit import ConfigError, loads_toml
from ttavo_jax.config.tune import parse_tune
from ttavo_jax.studies.tune import engine as tune
from ttavo_jax.studies.tune.evaluate import evaluation_table

TUNE = """\
[tune]
name = "tiny"
tune = ["weight_tracking"]
steps = 1
batch_size = 1
train_scenarios = 3
validation_scenarios = 0
test_scenarios = 2
duration = 20.0
encounters = "avoidable"

[generator]
vessels = [1, 2]
cpa_time = [8.0, 15.0]
start_distance = 8.0

[params]
heading_samples = 40
speed_samples = 5
boundary_samples = 36
depth_layers = 4
"""


def test_encounters_key_is_checked():
    with pytest.raises(ConfigError, match="tune.encounters"):
        parse_tune(
            loads_toml(TUNE.replace('"avoidable"', '"some"'), "t.toml"), "t.toml"
        )
    cfg = parse_tune(
        loads_toml(TUNE.replace('encounters = "avoidable"\n', ""), "t"), "t"
    )
    assert cfg.encounters == "all"
    assert tune.avoidable_mask(cfg, cfg.seed, 3, np.float32) is None


@pytest.mark.slow
def test_avoidable_mask_matches_the_classification():
    cfg = parse_tune(loads_toml(TUNE, "t.toml"), "t.toml")
    mask = tune.avoidable_mask(cfg, cfg.seed, 3, np.float32)
    assert mask.shape == (3,) and mask.dtype == bool
    scen, _ = tune.encounter_batch(cfg, cfg.seed, 3, np.float32)
    for i in range(3):
        one = jax.tree.map(lambda x, i=i: np.asarray(x)[i], scen)
        r = classify(
            cfg.config,
            cfg.start_params(np.float32),
            one,
            cfg.n_steps,
            cfg.model,
            key=jax.random.key(i),
        )
        assert mask[i] == (r.cls == "avoidable")
    if mask.any():
        kept, _ = tune.encounter_batch(cfg, cfg.seed, 3, np.float32, keep=mask)
        assert np.asarray(kept.dt).shape == (int(mask.sum()),)


def test_evaluation_table_reports_both():
    point = {
        "params": {"weight_tracking": 0.8},
        "safe_ci95": (0.1, 0.9),
        "safe_rate": 0.5,
        "tracking_error_mean": 1.0,
        "m_tet_min_mean": 1.0,
        "m_tet_min_median": 1.0,
        "m_tet_min_min": 1.0,
        "d_bd_min_mean": 1.0,
        "d_bd_min_median": 1.0,
        "d_bd_min_min": 1.0,
        "emergency_steps_mean": 0.0,
    }
    ev = {
        "test_scenarios": 4,
        "planner": "tta-vo",
        "model": "kinematic",
        "test_seed": 2,
        "n_steps": 10,
        "points": {"start": point},
    }
    ev["avoidable"] = dict(ev, test_scenarios=3)

    class Result:
        evaluation = ev

    text = evaluation_table(Result)
    assert "4 held-out encounters" in text
    assert "3 avoidable held-out encounters" in text
