"""``ttavo tune`` (ttavo_jax.studies.tune): the output folder, Ctrl-C, resume, and a
tiny real run.

The fast tests replace the soft objective and the hard evaluation by cheap stand-ins
(the optimiser, the log, the checkpoint and the files are real). The end-to-end run is
tiny (2 encounters × 3 s, coarse candidate grid, every docs/method.md §3 extension on)
and shared by the slow tests of its outputs: log.csv, params.toml (accepted by ``ttavo
simulate --params`` and ``ttavo sweep --params``), evaluation.md/.json.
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
from ttavo_jax.cli import tune as tune_cli
from ttavo_jax.cli.main import build_parser
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.params import apply_overrides, load_params_file
from ttavo_jax.config.scenario import load_scenario
from ttavo_jax.config.sweep import load_sweep
from ttavo_jax.config.tune import differentiable_planner, load_tune
from ttavo_jax.core import soft_rollout
from ttavo_jax.runtime import provenance
from ttavo_jax.sim.build import build
from ttavo_jax.sim.rollout import windowed
from ttavo_jax.studies.sweep.statistics import wilson_interval
from ttavo_jax.studies.tune import engine as tune

ROOT = Path(__file__).resolve().parents[2]

TINY = """\
[tune]
name = "tiny"
tune = ["weight_tracking", "weight_smoothness", "weight_speed", "release_threshold",
        "horizon"]
steps = 2
batch_size = 2
train_scenarios = 2
validation_scenarios = 2
validate_every = 1
test_scenarios = 6
duration = 3.0
learning_rate = 0.2
dtype = "float64"

[generator]
vessels = [1, 2]
cpa_time = [2.0, 4.0]
start_distance = 4.0

[params]
heading_samples = 40
speed_samples = 5
boundary_samples = 36
depth_layers = 4
risk_screening = "domain"
emergency = "max-clearance"
tether_constraint = "soft"
recovery_guard = true
"""

# For the stand-in runs: four steps, float32, every encounter set of 2 (one compiled
# generator for all of them).
FAKE = (
    TINY.replace("steps = 2\n", "steps = 4\n")
    .replace("test_scenarios = 6\n", "test_scenarios = 2\n")
    .replace('dtype = "float64"\n', "")
)


SCENARIO = """\
[scenario]
duration = 1.0
dt = 0.1
[usv]
position = [0.0, 0.0, 0.0]
[hrov]
position = [0.0, 0.0, -15.0]
route = [[0.0, 0.0], [100.0, 0.0]]
speed = 1.2
[[obstacle]]
length = 6.0
beam = 3.0
draft = 1.5
speed = 0.6
heading_deg = 180.0
position = [30.0, 0.0, 0.0]
"""

OUTPUTS = ("log.csv", "params.toml", "evaluation.md", "evaluation.json", "tune.toml")


def write(tmp_path: Path, text: str, name: str = "tune.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def read_log(path: Path) -> tuple[dict, list[dict[str, str]]]:
    """(provenance of the comment line, rows) of a log.csv."""
    with open(path) as f:
        first = f.readline()
        assert first.startswith("# provenance: ")
        rows = list(csv.DictReader(f))
    return json.loads(first[len("# provenance: ") :]), rows


def args_for(*argv: str):
    return build_parser().parse_args(["tune", *argv])


# ------------------------------------------------------------------ stand-ins (fast)
def _fake_value(raw, scenarios):
    n = int(jax.tree.leaves(scenarios)[0].shape[0])
    info = {k: jnp.full((n,), 0.1, raw.dtype) for k in soft_rollout.TERMS}
    info["emergency"] = jnp.zeros((n,), raw.dtype)
    return jnp.sum((raw - 0.3) ** 2) + 1.0, info


def fake_objective(planner, config, transforms, base, raw, scenarios, *static):
    return _fake_value(raw, scenarios)


def fake_objective_and_grad(planner, config, transforms, base, raw, scenarios, *static):
    return _fake_value(raw, scenarios), 2.0 * (raw - 0.3)


def fake_evaluate(cfg, points, scenarios, dtype):
    n = int(jax.tree.leaves(scenarios)[0].shape[0])
    summary = {
        "safe": 1,
        "safe_rate": 1 / n,
        "safe_ci95": list(wilson_interval(1, n)),
        **dict.fromkeys(
            (
                "tracking_error_mean",
                "m_tet_min_mean",
                "m_tet_min_median",
                "m_tet_min_min",
                "d_bd_min_mean",
                "d_bd_min_median",
                "d_bd_min_min",
                "emergency_steps_mean",
            ),
            0.0,
        ),
    }
    return {
        "test_seed": cfg.test_seed,
        "test_scenarios": n,
        "n_steps": cfg.n_steps,
        "planner": cfg.planner,
        "model": cfg.model,
        "points": {k: {**summary, "params": dict(v)} for k, v in points.items()},
    }


@pytest.fixture
def stand_ins(monkeypatch):
    monkeypatch.setattr(tune, "raw_objective", fake_objective)
    monkeypatch.setattr(tune, "objective_and_grad", fake_objective_and_grad)
    monkeypatch.setattr(tune, "evaluate", fake_evaluate)


REAL_STEP = tune.train_step


def interrupt_after(monkeypatch, n_steps: int) -> list[int]:
    """Make the n_steps+1-th call of ``train_step`` raise KeyboardInterrupt."""
    real, calls = REAL_STEP, []

    def step(task, state):
        if len(calls) == n_steps:
            raise KeyboardInterrupt
        calls.append(state.iteration)
        return real(task, state)

    monkeypatch.setattr(tune, "train_step", step)
    return calls


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_non_empty_out_is_refused_before_computing(tmp_path, capsys, monkeypatch):
    config = write(tmp_path, FAKE)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")

    def boom(*a, **k):
        raise AssertionError("computed something")

    monkeypatch.setattr(tune, "encounter_batch", boom)
    assert cli.main(["tune", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out}: --out: is not empty")
    assert "--resume" in err and "--overwrite" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # --resume on a folder that holds no tuning run, and --out naming a file.
    assert cli.main(["tune", str(config), "--out", str(out), "--resume"]) == 2
    assert "holds no tuning run" in capsys.readouterr().err
    assert cli.main(["tune", str(config), "--out", str(config)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="is not empty"):
        tune.run_tuning(load_tune(config), out)  # the library refuses too


def test_ctrl_c_propagates_and_keeps_a_valid_log(tmp_path, stand_ins, monkeypatch):
    config = write(tmp_path, FAKE)
    out = tmp_path / "out"
    out.mkdir()
    (out / "evaluation.json").write_text("{stale}")  # an earlier run's output
    (out / "notes.txt").write_text("mine")
    interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        tune_cli.run(args_for(str(config), "--out", str(out), "--overwrite", "--quiet"))
    names = sorted(p.name for p in out.iterdir())
    assert names == ["checkpoint.npz", "log.csv", "notes.txt", "tune.toml"]
    assert (out / "tune.toml").read_text() == FAKE
    prov, rows = read_log(out / "log.csv")
    assert prov["ttavo_jax"] == provenance()["ttavo_jax"]
    assert [int(r["iteration"]) for r in rows] == [0]
    assert math.isfinite(float(rows[0]["objective"]))
    # Through the entry point: one line, exit code 130; the log is still intact.
    interrupt_after(monkeypatch, 0)
    argv = ["tune", str(config), "--out", str(out), "--resume", "--quiet"]
    assert cli.main(argv) == 130
    assert read_log(out / "log.csv")[1] == rows
    # Stopped before its first iteration, a run leaves an empty folder (no block).
    early = tmp_path / "early"
    with pytest.raises(KeyboardInterrupt):
        tune.run_tuning(load_tune(config), early, verbose=False)
    assert early.is_dir() and not list(early.iterdir())


def test_resume_gives_the_uninterrupted_result(tmp_path, stand_ins, monkeypatch):
    config = write(tmp_path, FAKE)
    cfg = load_tune(config)
    whole = tune.run_tuning(cfg, tmp_path / "whole", verbose=False)
    part = tmp_path / "part"
    interrupt_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        tune.run_tuning(cfg, part, verbose=False)
    assert [int(r["iteration"]) for r in read_log(part / "log.csv")[1]] == [0, 1, 2]
    monkeypatch.setattr(tune, "train_step", REAL_STEP)
    resumed = tune.run_tuning(cfg, part, verbose=False, resume=True)
    assert without_wall(resumed.log) == without_wall(whole.log)
    assert resumed.tuned == whole.tuned
    assert resumed.chosen_iteration == whole.chosen_iteration
    assert resumed.evaluation["resumed_at_iteration"] == 3
    for name in OUTPUTS:
        assert (part / name).is_file(), name
    a = tomllib.loads((part / "params.toml").read_text())["params"]
    assert (
        a == tomllib.loads((tmp_path / "whole" / "params.toml").read_text())["params"]
    )


def test_resume_refuses_another_configuration(tmp_path, stand_ins, monkeypatch):
    config = write(tmp_path, FAKE)
    out = tmp_path / "out"
    interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        tune.run_tuning(load_tune(config), out, verbose=False)
    other = write(tmp_path, FAKE.replace("learning_rate = 0.2", "learning_rate = 0.3"))
    with pytest.raises(ConfigError) as info:
        tune.run_tuning(load_tune(other), out, verbose=False, resume=True)
    assert info.value.key == "--resume" and "'learning_rate'" in info.value.message


def test_encounter_batch_keeps_a_subset(tmp_path):
    """The ``keep`` mask drops encounters and keeps the others' own numbers."""
    cfg = load_tune(write(tmp_path, FAKE))
    first, _ = tune.encounter_batch(cfg, cfg.seed, 2, jnp.float32)  # 0, 1
    keep = np.array([False, True, True, False])
    kept, _ = tune.encounter_batch(cfg, cfg.seed, 4, jnp.float32, keep=keep)  # 1, 2
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(kept), strict=True):
        assert b.shape[0] == 2
        np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(b)[0])
    with pytest.raises(ValueError):
        tune.encounter_batch(cfg, cfg.seed, 4, jnp.float32, keep=np.zeros(4, bool))


# ---------------------------------------------------------------------- a real run
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune")
    config = write(tmp, TINY)
    out = tmp / "out"
    code = cli.main(["tune", str(config), "--out", str(out), "--quiet"])
    return code, out, load_tune(config)


@pytest.mark.slow
def test_tiny_run_writes_outputs(tiny_run):
    code, out, cfg = tiny_run
    assert code == 0
    for name in ("log.csv", "params.toml", "evaluation.md", "evaluation.json"):
        assert (out / name).is_file(), name
    assert (out / "tune.toml").read_text() == TINY
    _, rows = read_log(out / "log.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert set(cfg.tune) <= set(rows[0])
    for col in ("objective", "grad_norm", "validation", "tracking", "tether"):
        assert col in rows[0]
    for r in rows[:-1]:
        assert math.isfinite(float(r["objective"]))
        assert math.isfinite(float(r["validation"]))
    for r in rows:  # the parameters stay in their ranges
        assert 0.5 < float(r["release_threshold"]) < 0.99
        assert 2.0 < float(r["horizon"]) < 30.0
        assert float(r["weight_speed"]) > 0


@pytest.mark.slow
def test_outputs_record_provenance(tiny_run):
    _, out, _ = tiny_run
    expected = provenance()
    log_prov, _ = read_log(out / "log.csv")
    ev = json.loads((out / "evaluation.json").read_text())
    meta = tomllib.loads((out / "params.toml").read_text())["provenance"]
    for prov in (log_prov, ev["provenance"], meta):
        assert prov["ttavo_jax"] == expected["ttavo_jax"]
        assert prov["jax"] == expected["jax"] and prov["numpy"] == expected["numpy"]
        assert prov["python"] == expected["python"]
        assert prov["xla_flags"] == expected["xla_flags"]
        assert prov["device"] == expected["device"]
        assert prov.get("git_commit") == expected["git_commit"]
    md = (out / "evaluation.md").read_text()
    assert f"ttavo_jax {expected['ttavo_jax']}" in md and f"JAX {expected['jax']}" in md


@pytest.mark.slow
def test_params_file_is_accepted_by_simulate_and_sweep(tiny_run, tmp_path):
    _, out, cfg = tiny_run
    params_file = out / "params.toml"
    values = load_params_file(params_file)
    assert set(cfg.tune) <= set(values)
    assert values["emergency"] == "max-clearance"  # the run's static settings too
    assert values["heading_samples"] == 40
    meta = tomllib.loads(params_file.read_text())["tune"]
    assert meta["planner"] == "tta-vo" and meta["name"] == "tiny"
    sweep = load_sweep(ROOT / "sweeps" / "smoke.toml", params_file)
    assert sweep.points[0].values["horizon"] == pytest.approx(values["horizon"])
    # What `ttavo simulate --params` does with it (without running the rollout).
    scenario = write(tmp_path, SCENARIO, "one.toml")
    spec = apply_overrides(
        load_scenario(scenario), str(scenario), [(str(params_file), values)]
    )
    assert spec.params["horizon"] == values["horizon"]
    assert build(spec).config.emergency == "max-clearance"


@pytest.mark.slow
def test_evaluation_is_consistent(tiny_run):
    _, out, cfg = tiny_run
    ev = json.loads((out / "evaluation.json").read_text())
    assert set(ev["points"]) == {"start", "tuned"}
    assert ev["test_scenarios"] == cfg.test_scenarios == 6
    safe = {}
    for label, p in ev["points"].items():
        runs = p["per_run"]
        assert len(runs["safe"]) == 6
        assert p["safe"] == sum(runs["safe"])
        assert p["safe_ci95"] == pytest.approx(list(wilson_interval(p["safe"], 6)))
        assert p["d_bd_min_min"] == pytest.approx(min(runs["d_bd_min"]))
        assert p["m_tet_min_mean"] == pytest.approx(np.mean(runs["m_tet_min"]))
        safe[label] = np.asarray(runs["safe"], bool)
    pr = ev["paired"]
    assert pr["only_tuned_safe"] == int((safe["tuned"] & ~safe["start"]).sum())
    assert pr["only_start_safe"] == int((safe["start"] & ~safe["tuned"]).sum())
    assert ev["points"]["start"]["params"]["weight_speed"] == 0.0
    text = (out / "evaluation.md").read_text()
    assert "95 % Wilson CI" in text and "| tuned:" in text and "| start:" in text


@pytest.mark.slow
def test_tiny_run_takes_finite_steps(tiny_run):
    _, out, cfg = tiny_run
    _, rows = read_log(out / "log.csv")
    assert all(r["skipped"] == "0" for r in rows[:-1])
    assert float(rows[-1]["horizon"]) != pytest.approx(8.5, abs=1e-6)


@pytest.mark.slow
def test_objective_gradient_matches_finite_differences(tiny_run):
    """Reverse mode vs central differences of the soft objective (float64), on the
    tiny run's training batch: the same compiled function as the run."""
    _, _, cfg = tiny_run
    dtype = jnp.float64
    with jax.enable_x64(True):
        base = cfg.soft_params(dtype)
        config = windowed(cfg.config, base)
        planner = differentiable_planner(config)
        transforms = cfg.transforms()
        scen, _ = tune.encounter_batch(cfg, cfg.seed, cfg.batch_size, dtype)
        static = (cfg.n_steps, cfg.model, cfg.objective)

        def run(raw):
            (value, _), grad = tune.objective_and_grad(
                planner, config, transforms, base, raw, scen, *static
            )
            return float(value), np.asarray(grad)

        raw0 = np.asarray([t.raw0() for t in transforms])
        raw0[2] = 1.0  # w3 at 0.05·e: away from the start value
        value, grad = run(jnp.asarray(raw0))
        assert value > 0 and np.all(np.isfinite(grad))
        h = 1e-5
        fd = []
        for i in range(len(raw0)):
            e = np.zeros_like(raw0)
            e[i] = h
            fd.append(
                (run(jnp.asarray(raw0 + e))[0] - run(jnp.asarray(raw0 - e))[0]) / 2 / h
            )
    np.testing.assert_allclose(grad, fd, rtol=1e-3, atol=1e-6 * abs(value))
    assert np.sum(np.abs(fd) > 1e-6 * abs(value)) >= 3  # most parameters matter here
