"""``ttavo tune`` on a plug-in planner: its own declared parameters, tuned through its
own differentiable step and judged with the same planner; the errors of a planner
that cannot be tuned.

The run is tiny (2 encounters × 3 s, coarse metrics grid, float64) and uses the
potential-field example (examples/my_planner.py).
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ttavo_jax import cli
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.params import load_params_file
from ttavo_jax.config.tune import differentiable_planner, load_tune
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.sim.rollout import windowed
from ttavo_jax.studies.tune import engine as tune

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = f"{ROOT / 'examples' / 'my_planner.py'}:PLANNER"

TINY = f"""\
[tune]
name = "tiny-plugin"
tune = ["gain", "clearance", "repulsion"]
steps = 2
batch_size = 2
train_scenarios = 2
validation_scenarios = 0
test_scenarios = 2
duration = 3.0
learning_rate = 0.5
dtype = "float64"

[generator]
vessels = [1, 2]
cpa_time = [2.0, 4.0]
start_distance = 4.0

[params]
planner = "{EXAMPLE}"
boundary_samples = 36
depth_layers = 4

[planner_params]
repulsion = 2.0

[bounds]
clearance = [5.0, 60.0]
"""

NOT_DIFFERENTIABLE = """\
import jax.numpy as jnp
from ttavo_jax import Command, ParamSpec, Planner

def step(params, obs, state, dt):
    return Command(jnp.zeros(()), jnp.zeros(()), obs.tether_length), state

PLANNER = Planner("frozen", lambda p, o: {}, step, (ParamSpec("k", 1.0, 0.0, 2.0),))
"""


def write(tmp_path: Path, text: str, name: str = "tune.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def plugin_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune_plugin")
    config = write(tmp, TINY)
    out = tmp / "out"
    code = cli.main(["tune", str(config), "--out", str(out), "--quiet"])
    return code, out, load_tune(config)


def test_config_takes_the_planners_own_parameters(tmp_path):
    cfg = load_tune(write(tmp_path, TINY))
    assert cfg.planner == EXAMPLE and cfg.tune == ("gain", "clearance", "repulsion")
    assert dict(cfg.planner_start) == {"gain": 0.3, "clearance": 25.0, "repulsion": 2.0}
    kinds = {t.key: (t.kind, t.low, t.high) for t in cfg.transforms()}
    # Declared bounds by default, [bounds] where given.
    assert kinds == {
        "gain": ("interval", 0.0, 5.0),
        "clearance": ("interval", 5.0, 60.0),
        "repulsion": ("interval", 0.0, 10.0),
    }
    soft = differentiable_planner(cfg.config)
    assert soft is load_planner(EXAMPLE)  # a differentiable plug-in is tuned itself
    p = cfg.soft_params(jnp.float32)
    assert set(p.planner) == {"gain", "clearance", "repulsion"}


TUNED = 'tune = ["gain", "clearance", "repulsion"]'
BAD = [
    (TUNED, 'tune = ["gain", "bogus"]', "tune.tune[1]", "not tunable"),
    (
        "clearance = [5.0, 60.0]",
        "clearance = [5.0, 300.0]",
        "bounds.clearance",
        "declared bounds",
    ),
    (
        "repulsion = 2.0\n",
        "repulsion = 20.0\n",
        "planner_params.repulsion",
        "must be in",
    ),
    (
        "repulsion = 2.0\n",
        "repulsion = 2.0\nwidth = 1.0\n",
        "planner_params.width",
        "unknown parameter",
    ),
    (
        "[bounds]",
        "[temperatures]\ncost = 0.1\n\n[bounds]",
        "temperatures",
        "differentiable itself",
    ),
]


@pytest.mark.parametrize("old,new,key,fragment", BAD, ids=[b[2] for b in BAD])
def test_bad_plugin_tuning_file_one_line_error(
    tmp_path, capsys, old, new, key, fragment
):
    path = write(tmp_path, TINY.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_tune(path)
    assert info.value.key == key and fragment in info.value.message
    assert cli.main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: {key}: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("reference", ["rh-search", "FILE"])
def test_planner_without_differentiable_is_refused(tmp_path, capsys, reference):
    if reference == "FILE":
        reference = f"{write(tmp_path, NOT_DIFFERENTIABLE, 'frozen.py')}:PLANNER"
    text = TINY.replace(f'planner = "{EXAMPLE}"', f'planner = "{reference}"')
    text = text.replace(TUNED, 'tune = ["horizon"]')
    text = text.split("[planner_params]")[0]
    path = write(tmp_path, text)
    assert cli.main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: params.planner: planner ")
    assert "is not differentiable" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_gradient_is_finite_and_nonzero_on_the_declared_parameters(tmp_path):
    cfg = load_tune(write(tmp_path, TINY))
    with jax.enable_x64(True):
        dtype = jnp.float64
        base = cfg.soft_params(dtype)
        config = windowed(cfg.config, base)
        planner = differentiable_planner(config)
        transforms = cfg.transforms()
        scen, _ = tune.encounter_batch(cfg, cfg.seed, cfg.batch_size, dtype)
        raw = jnp.asarray([t.raw0() for t in transforms], dtype)
        (value, _), grad = tune.objective_and_grad(
            planner,
            config,
            transforms,
            base,
            raw,
            scen,
            cfg.n_steps,
            cfg.model,
            cfg.objective,
        )
    grad = np.asarray(grad)
    assert math.isfinite(float(value)) and grad.shape == (3,)
    assert np.all(np.isfinite(grad)) and np.all(grad != 0.0), grad


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        assert f.readline().startswith("# provenance: ")
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_plugin_run_writes_outputs_within_bounds(plugin_run):
    code, out, cfg = plugin_run
    assert code == 0
    for name in ("log.csv", "params.toml", "evaluation.md", "evaluation.json"):
        assert (out / name).is_file(), name
    rows = read_rows(out / "log.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    for r in rows[:-1]:
        assert math.isfinite(float(r["objective"])) and r["skipped"] == "0"
        assert float(r["grad_norm"]) > 0
    for r in rows:  # inside the declared bounds, [bounds] for the clearance
        assert 0.0 < float(r["gain"]) < 5.0
        assert 5.0 < float(r["clearance"]) < 60.0
        assert 0.0 < float(r["repulsion"]) < 10.0
    assert float(rows[-1]["gain"]) != pytest.approx(0.3, abs=1e-9)  # it moved
    # params.toml: the tuned own parameters in [planner_params], read back.
    data = tomllib.loads((out / "params.toml").read_text())
    assert set(data["planner_params"]) == {"gain", "clearance", "repulsion"}
    assert data["tune"]["planner"] == EXAMPLE
    assert (
        load_params_file(out / "params.toml")["gain"] == data["planner_params"]["gain"]
    )


@pytest.mark.slow
def test_plugin_run_is_judged_with_the_same_planner(plugin_run):
    _, out, cfg = plugin_run
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["planner"] == EXAMPLE
    start, tuned = ev["points"]["start"], ev["points"]["tuned"]
    assert start["params"] == {"gain": 0.3, "clearance": 25.0, "repulsion": 2.0}
    assert set(tuned["params"]) == {"gain", "clearance", "repulsion"}
    assert len(tuned["per_run"]["safe"]) == 2 and "paired" in ev


def test_example_tune_file_is_valid(monkeypatch):
    """examples/tune_my_planner.toml (docs/results/tuning.md), from the repository
    root as documented: the example's four declared parameters, from its defaults."""
    monkeypatch.chdir(ROOT)
    cfg = load_tune(ROOT / "examples" / "tune_my_planner.toml")
    planner = load_planner(cfg.planner)
    assert planner.differentiable and cfg.encounters == "avoidable"
    assert set(cfg.tune) == {p.name for p in planner.params}
    assert dict(cfg.planner_start) == planner.defaults()
