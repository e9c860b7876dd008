"""Benchmark (``ttavo bench``): the workload is fixed, the recorded planner states
rebuild the planner's memory, the JSON record has the documented schema with the
provenance, the operation counter counts what it should, and nothing fails silently.

Timings themselves are not tested (STYLE: benchmarks are scripts, not timed tests).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from bench_cases import benchmark_and_paper, jax_trajectory

from ttavo_jax.cli import main
from ttavo_jax.studies.bench import inputs as bench_inputs
from ttavo_jax.studies.bench import planner_speed, profile, profile_report, roofline
from ttavo_jax.studies.bench import throughput as bench

ROOT = Path(__file__).resolve().parents[2]
PROVENANCE_KEYS = {"ttavo_jax", "git_commit", "python", "jax", "numpy", "device"}


@pytest.fixture(scope="module")
def closed_loops():
    case = benchmark_and_paper()
    return jax_trajectory(case), case.params, case.scenario


@pytest.mark.slow
def test_planner_inputs_rebuild_the_recorded_memory(closed_loops):
    traj, params, scenario = closed_loops
    with jax.enable_x64(True):
        obs, memory = bench_inputs.planner_inputs(traj, scenario, params)
    np.testing.assert_allclose(memory.tether_length[:, 0], 22.5)
    np.testing.assert_array_equal(memory.tether_length[:, 1:], traj.L_tet[:, :-1])
    np.testing.assert_array_equal(memory.heading_cmd[:, 1:], traj.psi_cmd[:, :-1])
    np.testing.assert_allclose(memory.separation_dir[:, 0], [[-1.0, 0.0]] * 2)
    np.testing.assert_array_equal(obs.usv_position, traj.p_usv)


def test_encounters_are_fixed_and_prefix_stable():
    with jax.enable_x64(True):
        _, _, a = bench_inputs.encounter_batch(3, jnp.float64, seed=5)
        _, _, b = bench_inputs.encounter_batch(5, jnp.float64, seed=5)
        _, _, c = bench_inputs.encounter_batch(3, jnp.float64, seed=6)
    np.testing.assert_array_equal(a.obstacles.position, b.obstacles.position[:3])
    assert not np.allclose(a.obstacles.position, c.obstacles.position)
    assert a.obstacles.position.shape == (3, 3, 3)


def test_planner_step_on_recorded_states_takes_the_baseline_decisions():
    """The planner-step timing runs on the NumPy baseline's states: in float64 the
    batched step decides as the baseline did at every state."""
    with jax.enable_x64(True):
        states, modes, reference = bench_inputs.recorded_states(2, 200, jnp.float64)
        out = bench.planner_step(
            states.config, states.params, states.obs, states.memory, states.dt, 16
        )
    np.testing.assert_array_equal(np.asarray(out[2]), modes.reshape(-1))
    assert states.size == 400 and reference["scenarios"] == 2
    assert 0 < reference["grid_fraction"] < 1


def test_count_ops_multiplies_loops():
    def f(x):
        y = jax.lax.fori_loop(0, 5, lambda i, u: u * u + 1.0, x)  # 2 ops × 5
        return jnp.sqrt(y) / 2.0 + jnp.sin(y).sum()

    counts = roofline.count_ops(jax.make_jaxpr(f)(jnp.ones(4)))
    # 4 elements: the scan 5 × (mul, add per element + the counter's add), + the add
    assert counts["arith"] == 5 * (2 * 4 + 1) + 4
    assert counts["sqrt"] == 4
    assert counts["div"] == 4
    assert counts["transcendental"] == 4
    assert counts["reduce"] == 4


def test_xla_cost_analysis_failure_is_a_warning():
    def broken(x):
        raise RuntimeError("no lowering")

    with pytest.warns(RuntimeWarning, match="cost analysis of 'broken' failed"):
        assert roofline.xla_flops("broken", broken, jnp.ones(3)) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert roofline.xla_flops("ok", lambda x: x * x + 1.0, jnp.ones(3)) > 0


def test_unknown_cpu_clock_is_a_warning(monkeypatch):
    def no_cpuinfo(*args, **kwargs):
        raise OSError("no /proc")

    monkeypatch.setattr(roofline, "open", no_cpuinfo, raising=False)
    with pytest.warns(RuntimeWarning, match="no CPU clock"):
        assert roofline.cpu_ghz() == roofline.FALLBACK_GHZ


@pytest.mark.slow
def test_cli_json_schema(capsys):
    code = main(["bench", "--json", "--batches", "1,4", "--steps", "20"])
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    assert record["dtype"] == "float32"
    assert record["cpu_count"] >= 1
    assert PROVENANCE_KEYS <= set(record["provenance"])
    prov = record["provenance"]
    assert isinstance(prov["jax"], str) and prov["device"]
    assert "device" not in record and "jax_version" not in record  # one mechanism
    assert record["numpy_reference_steps_per_s"] > 0
    rows = record["results"]
    assert {(r["what"], r["batch"]) for r in rows} == {
        (w, b) for w in ("planner-step", "rollout") for b in (1, 4)
    }
    for r in rows:
        assert r["dtype"] == "float32"
        assert r["compile_s"] > 0 and r["steps_per_s"] > 0
        assert 0.0 <= r["grid_fraction"] <= 1.0
        assert 1 <= r["capacity"] <= r["batch"]
        assert r["speedup_vs_numpy"] > 0
    for r in rows:
        if r["what"] == "rollout":
            assert r["window_overflow_steps"] == 0
            assert r["steps"] == 20
    text = bench.format_report(record)
    assert "planner-step" in text and prov["device"] in text


@pytest.mark.slow
def test_cli_model_times_the_vehicle_step(capsys):
    """``--model 3dof``: rollout rows under it, usv-step rows, the vehicle's share."""
    argv = ["bench", "--json", "--batches", "4", "--steps", "20", "--model", "3dof"]
    assert main([*argv, "--numpy-scenarios", "1"]) == 0
    record = json.loads(capsys.readouterr().out)
    rows = {r["what"]: r for r in record["results"]}
    assert rows["rollout"]["model"] == rows["usv-step"]["model"] == "3dof"
    assert record["model"] == "3dof" and 0 < record["vehicle_cost"]["4"] < 1
    assert "one vehicle step costs" in bench.format_report(record)


def test_cli_checks_save_json_before_running(tmp_path, capsys, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("the benchmark ran")

    monkeypatch.setattr(bench, "run_benchmark", never)
    target = tmp_path / "missing" / "bench.json"
    assert main(["bench", "--save-json", str(target)]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("error: ") and "--save-json" in err and "does not exist" in err
    )
    assert err.count("\n") == 1 and not target.parent.exists()


@pytest.mark.parametrize(
    "argv", [["--batches", "0"], ["--batches", "1,x"], ["--steps", "0"]]
)
def test_cli_bad_options_are_one_line(argv, capsys):
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: command line: ") and err.count("\n") == 1


def test_sweeps_holds_only_configuration_files():
    """``ttavo bench`` is the benchmark's command: no script in the data folder."""
    files = [p for p in (ROOT / "sweeps").rglob("*") if p.is_file()]
    assert files and all(p.suffix == ".toml" for p in files), files


def _check_profile_weights(record):
    """The engine's work counts on the profiled batch and the per-step weights."""
    batch, cap, slots = record["batch"], record["capacity"], record["fallback_slots"]
    grid, pairs = record["grid_fraction"], record["pairs_per_step"]
    undecided = record["undecided_pairs_per_step"]
    assert grid > 0  # the batch exercises the evade parts
    # each needing scenario has 1 to N in-risk obstacles (v_nom forbidden by one)
    assert grid <= pairs <= grid * record["obstacle_slots"]
    assert 0 <= undecided <= pairs and record["vo_screen"]
    calls = record["calls_per_step"]
    assert list(calls) == list(profile.ROUND_PARTS)
    whole = {  # calls per scenario-step on whole rounds
        profile.WINDOW: (record["rounds"], cap, grid),
        profile.SELECTION: (record["rounds"], cap, grid),
        profile.SCREEN: (record["pair_rounds"], cap, pairs),
        profile.EXACT: (record["fallback_rounds"], slots, undecided),
    }
    for name, (rounds, size, count) in whole.items():
        assert calls[name] == pytest.approx(rounds * size / batch), name
        assert count <= calls[name] < count + size / batch, name
    assert record["evade_evaluations_per_step"] == calls[profile.WINDOW]
    flops = record["flops_per_call"]
    once = ("observe", "prelude", "finish", "metrics", "vehicle update")
    for k in roofline.FLOP_CATEGORIES:
        total = sum(flops[n][k] for n in once)
        total += sum(n * flops[name][k] for name, n in calls.items())
        assert record["flops_per_step"][k] == pytest.approx(total), k


@pytest.mark.slow
def test_profile_record(tmp_path, capsys, monkeypatch):
    with jax.enable_x64(False):
        record = profile.run_profile(16, 200, 8, jnp.float32, numpy_scenarios=2)
    names = [r["part"] for r in record["parts"]]
    assert names[0] == "observe" and names[-1] == "whole step (one jit)"
    assert "evade (compacted)" in names and set(profile.ROUND_PARTS) <= set(names)
    assert not any(name.startswith("evade/one round") for name in names)
    for name, counts in record["flops_per_call"].items():
        assert counts["arith"] > 0, name
        assert counts["xla_flops"] is not None, name
    assert record["capacity"] == 8 and record["roofline"]["bound_steps_per_s"] > 0
    _check_profile_weights(record)
    assert PROVENANCE_KEYS <= set(record["provenance"])
    text = profile_report.format_profile(record)
    assert "roofline" in text and "whole step (one jit)" in text
    assert f"{record['pairs_per_step']:.3f} per scenario-step" in text
    assert profile.EXACT in text and "pair VO exact ×" in text
    # the command prints the profile and saves the record (not run a second time)
    calls = []
    fake = lambda *a: calls.append(a) or record  # noqa: E731
    monkeypatch.setattr(profile, "run_profile", fake)
    import ttavo_jax.studies.bench as bench_package  # the CLI imports it from here

    monkeypatch.setattr(bench_package, "run_profile", fake)
    out = tmp_path / "profile.json"
    argv = ["bench", "--profile", "--profile-batch", "4", "--save-json", str(out)]
    assert main(argv) == 0
    assert calls[0][0] == 4 and json.loads(out.read_text())["batch"] == 16
    assert capsys.readouterr().out.startswith("ttavo bench --profile")


NUMPY_TTA_VO = "ttavo_jax.studies.bench.numpy_planner:NUMPY_TTA_VO"


@pytest.mark.slow
def test_cli_planner_times_it_beside_the_builtin(capsys):
    argv = ["--planner", NUMPY_TTA_VO, "--batches", "2", "--steps", "5"]
    assert main(["bench", "--json", "--repeats", "1", *argv]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["planner"] == NUMPY_TTA_VO and record["dtype"] == "float32"
    rows = record["results"]
    assert [(r["planner"], r["batch"], r["steps"]) for r in rows] == [
        (NUMPY_TTA_VO, 2, 5),
        ("tta-vo", 2, 5),
    ]
    assert all(r["steps_per_s"] > 0 and r["invalid_runs"] == 0 for r in rows)
    assert rows[0]["vs_builtin"] > 0
    assert rows[0]["agreement"]["safe_equal"] == rows[0]["agreement"]["runs"] == 2
    text = planner_speed.format_planner_report(record)
    assert "NUMPY_TTA_VO" in text and "safe 2/2 equal" in text


@pytest.mark.parametrize(
    "argv", [["--planner", "no-such-planner"], ["--planner", "tta-vo", "--profile"]]
)
def test_cli_planner_errors_are_one_line(argv, capsys):
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


@pytest.mark.parametrize(
    "argv",
    [["--sweep", "--profile"], ["--sweep", "3", "--avoid", "2"], ["--sweep", "0"]],
)
def test_cli_sweep_mode_bad_combinations_are_one_line(argv, capsys):
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: command line: ") and err.count("\n") == 1


def test_sweep_mode_phases_from_the_sweeps_timing(tmp_path, monkeypatch, capsys):
    """``--sweep N``: the phases come from the sweep's own timing.json (the sweep
    itself replaced here by a stub that writes one)."""
    from ttavo_jax.studies import sweep as sweep_pkg
    from ttavo_jax.studies.bench import sweep as bench_sweep

    seen = {}

    def fake_run_sweep(sweep, out, progress=True):
        seen["sweep"] = sweep
        out.mkdir(parents=True)
        session = {
            "total_s": 10.0,
            "avoidability_s": 4.0,
            "after_compile_wait_s": 1.0,
            "groups": [
                {"compile_s": 3.0, "compile_ahead_s": 2.0, "compile_wait_s": 0.5,
                 "run_s": 5.0},
                {"compile_s": 1.0, "compile_ahead_s": 0.0, "compile_wait_s": 0.0,
                 "run_s": 1.0},
            ],
        }  # fmt: skip
        (out / "timing.json").write_text(json.dumps({"sessions": [session]}))

    monkeypatch.setattr(sweep_pkg, "run_sweep", fake_run_sweep)
    record = bench_sweep.run_sweep_benchmark(7, lambda line: None)
    assert seen["sweep"].scenarios == 7 and seen["sweep"].chunk_size == 7
    assert record["runs_s"] == 6.0
    assert record["compile_s"] == pytest.approx(2.5)  # 1 + 1 on the main, 0.5 waited
    assert record["compile_thread_s"] == 2.0
    assert record["classification_s"] == 5.0
    assert record["generation_s"] == pytest.approx(10.0 - 6.0 - 2.5 - 1.0)
    assert "classification" in bench_sweep.format_sweep(record)
