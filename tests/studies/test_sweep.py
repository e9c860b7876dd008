"""Sweeps: one compilation per static combination, kill/interrupt/resume, config-hash
refusal, corrupt chunks, provenance and summary, export → simulate equality."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sweep_data import ENV, ROOT, SMOKE, cli_command, cli_main, run_cli, tiny

import ttavo_jax
import ttavo_jax._version
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.sweep import load_sweep, memory_estimate
from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.core.types import PARAM_KEYS, RH_PARAM_KEYS
from ttavo_jax.studies.sweep import chunks as store
from ttavo_jax.studies.sweep import engine as sweep
from ttavo_jax.studies.sweep import outputs as sweep_outputs
from ttavo_jax.studies.sweep import runner
from ttavo_jax.studies.sweep.table import results_columns

PROVENANCE_KEYS = {"ttavo_jax", "git_commit", "python", "jax", "numpy", "xla_flags",
                   "device", "determinism"}  # fmt: skip


# ------------------------------------------------------------------ execution semantics
@pytest.mark.slow
def test_one_compilation_per_static_combination(tmp_path):
    path = tiny(
        tmp_path,
        """
        [[grid]]
        planner = ["tta-vo", "basic-vo"]
        [[grid]]
        release_threshold = 0.8
        weight_speed = [0.5, 1.0]
        heading_step_max = 0.05
        """,
        scenarios=5,
        chunk=2,
    )
    sw = load_sweep(path)
    assert len(sw.points) == 4 and len(sw.groups()) == 2
    before = dict(runner.TRACE_COUNTS)
    compiled_before = dict(runner.COMPILE_COUNTS)
    result = sweep.run_sweep(sw, tmp_path / "out", progress=False)
    traces = {k: v - before.get(k, 0) for k, v in runner.TRACE_COUNTS.items()}
    traces = {k: v for k, v in traces.items() if v}
    compiled = {
        k: v - compiled_before.get(k, 0) for k, v in runner.COMPILE_COUNTS.items()
    }
    compiled = {k: v for k, v in compiled.items() if v}
    # 3 points × 5 scenarios = 8 chunks for tta-vo, 3 for basic-vo: two traces, and
    # (one device here) two compilations (tests/sim/test_sharding.py: one per device).
    assert sorted(traces.values()) == [1, 1]
    assert sorted(compiled.values()) == [1, 1]
    assert {(c, m) for c, m, _ in compiled} == set(traces)
    assert [(g["chunks"], g["traces"], g["compilations"]) for g in
            result.timing["groups"]] == [(8, 1, 1), (3, 1, 1)]  # fmt: skip
    assert {(c.planner, m) for c, m in traces} == {
        ("tta-vo", "kinematic"),
        ("basic-vo", "kinematic"),
    }
    chunks = sorted((tmp_path / "out" / "chunks").glob("chunk-*.npz"))
    assert len(chunks) == 8 + 3
    # A run of the batch equals the same run alone (rollout of one scenario), here
    # for a point whose own heading window is narrower than its group's.
    from ttavo_jax.sim.export import take
    from ttavo_jax.sim.rollout import rollout

    for j, s in [(2, 4)]:
        p = sw.points[j]
        _, m = rollout(
            p.config(),
            p.params(np.float64),
            take(result.scenarios, s),
            sw.n_steps,
            p.model,
            False,
        )
        alone = run_metrics_dict(m)
        for key, value in alone.items():
            np.testing.assert_array_equal(
                np.asarray(value), result.metrics[key][j, s], err_msg=key
            )


def test_memory_estimate_bounds_the_compiled_chunk(tmp_path):
    """The size check's chunk estimate is an upper bound of what XLA allocates."""
    from ttavo_jax.sim.rollout import windowed

    sw = load_sweep(tiny(tmp_path, "", scenarios=8, chunk=8))
    scen, _ = sweep.generate_scenarios(sw)
    (config, model), _ = sw.groups()[0]
    with sweep.x64(sw):
        params = sweep._stack([sw.points[0].params(np.float64)] * 8)
        fn = runner.chunk_function(windowed(config, params), model, sw.n_steps, 8)
        mem = fn.lower(params, scen).compile().memory_analysis()
    used = (
        mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
    )
    assert used <= memory_estimate(sw)["chunk"]


@pytest.mark.slow
def test_existing_output_and_config_hash_refusal(tmp_path, capsys, monkeypatch):
    grid = "[[grid]]\nplanner = 'basic-vo'\n"
    path = tiny(tmp_path, grid, scenarios=2, chunk=4)
    out = tmp_path / "out"
    assert cli_main([str(path), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    csv_bytes = (out / "results.csv").read_bytes()
    stamp = (out / "chunks" / "chunk-00-00000.npz").stat().st_mtime_ns
    # A directory that holds a sweep is never overwritten without --resume.
    assert cli_main([str(path), "--out", str(out), "--no-progress"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    # Resuming a finished sweep recomputes nothing and rewrites identical results.
    assert cli_main([str(path), "--out", str(out), "--resume", "--no-progress"]) == 0
    capsys.readouterr()
    assert (out / "chunks" / "chunk-00-00000.npz").stat().st_mtime_ns == stamp
    assert (out / "results.csv").read_bytes() == csv_bytes
    # A different configuration (seed) is refused, naming what differs.
    other = tiny(tmp_path, grid, scenarios=2, chunk=4, seed=1, name="t2.toml")
    assert cli_main([str(other), "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert (
        "config_hash" in err and "refusing to resume a different configuration" in err
    )
    assert "differs in: seed 0 → 1" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    stored = json.loads((out / "sweep.json").read_text())
    assert stored["config_hash"] == load_sweep(path).config_hash
    # A different --params file changes the hash too.
    params = tmp_path / "p.toml"
    params.write_text("[params]\nhorizon = 9.0\n")
    assert (
        cli_main([str(path), "--out", str(out), "--resume", "--params", str(params)])
        == 2
    )
    capsys.readouterr()
    # Another package version: the hash differs, the message names the versions.
    monkeypatch.setattr(ttavo_jax._version, "__version__", "99.0.0")
    assert cli_main([str(path), "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"differs in: ttavo_jax {stored['sweep']['ttavo_jax']} → 99.0.0" in err


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """Two points (two static groups) × 3 scenarios in chunks of 2, run in-process."""
    folder = tmp_path_factory.mktemp("tiny")
    path = tiny(folder, "[grid]\nplanner = ['tta-vo', 'basic-vo']\n", scenarios=3)
    sw = load_sweep(path)
    result = sweep.run_sweep(sw, folder / "out", progress=False)
    return sw, folder / "out", result


@pytest.mark.slow
def test_provenance_and_summary(tiny_run):
    sw, out, result = tiny_run
    manifest = json.loads((out / "sweep.json").read_text())
    (session,) = json.loads((out / "timing.json").read_text())["sessions"]
    summary = json.loads((out / "summary.json").read_text())
    for record in (manifest["provenance"], session["provenance"],
                   summary["provenance"]):  # fmt: skip
        assert PROVENANCE_KEYS <= set(record)
        assert record["ttavo_jax"] == ttavo_jax.__version__
    assert manifest["sweep"]["ttavo_jax"] == ttavo_jax.__version__
    footer = (out / "report.md").read_text().split("\n---\n")[-1]
    assert f"ttavo_jax {ttavo_jax.__version__}" in footer and "JAX" in footer
    assert summary["config_hash"] == sw.config_hash
    assert [p["label"] for p in summary["points"]] == ["tta-vo", "basic-vo"]
    for j, p in enumerate(summary["points"]):
        safe = result.metrics["safe"][j]
        assert p["runs"] == 3 and p["safe"] == int(safe.sum())
        lo, hi = p["safe_rate_ci95"]
        assert lo <= p["safe_rate"] <= hi
        assert p["median"]["d_bd_min"] == pytest.approx(
            float(np.median(result.metrics["d_bd_min"][j]))
        )
        assert set(p["failures"]) >= {"domain", "tether", "both", "unsafe"}


@pytest.mark.slow
def test_extra_per_encounter_columns(tiny_run, tmp_path):
    _, _, result = tiny_run
    header, rows = results_columns(result)
    extra = {"avoidability": np.array([1.0, 0.0, np.nan]),
             "reference_d_bd_min": np.arange(6.0).reshape(2, 3)}  # fmt: skip
    header2, rows2 = results_columns(result, extra)
    assert header2 == [*header, "avoidability", "reference_d_bd_min"]
    assert [r[:-2] for r in rows2] == rows
    assert [r[-2:] for r in rows2] == [["1", "0"], ["0", "1"], ["", "2"],
                                       ["1", "3"], ["0", "4"], ["", "5"]]  # fmt: skip
    sweep_outputs.write_results(result, tmp_path, extra=extra)
    with np.load(tmp_path / "results.npz") as f:
        assert f["extra_reference_d_bd_min"].shape == (2, 3)
    with pytest.raises(ValueError, match="avoidability"):
        results_columns(result, {"avoidability": np.zeros(4)})


@pytest.mark.slow
def test_corrupt_chunks_are_named_and_recomputed(tiny_run, tmp_path, capsys):
    sw, done, _ = tiny_run
    out = tmp_path / "out"
    shutil.copytree(done, out)
    (out / "timing.json").unlink()
    reference = (out / "results.csv").read_bytes()
    first, second = (out / "chunks" / f"chunk-00-0000{c}.npz" for c in (0, 1))
    valid = first.read_bytes()
    first.write_bytes(valid[:100])  # truncated
    second.write_bytes(valid)  # a whole file, but chunk 0's runs
    capsys.readouterr()
    result = sweep.run_sweep(sw, out, resume=True, progress=False)
    err = capsys.readouterr().err
    assert f"warning: unreadable chunk file, computing it again ({first}" in err
    assert f"warning: chunk file {second} holds other runs than planned" in err
    assert result.timing["runs_stored"] == 3  # group 1's two chunks
    assert result.timing["groups"][0]["chunks"] == 2
    assert (out / "results.csv").read_bytes() == reference


def test_failed_start_leaves_nothing_that_blocks_the_rerun(tmp_path, capsys):
    out = tmp_path / "out"
    bad = tiny(tmp_path, "", scenarios=2, chunk=2).read_text()
    path = tmp_path / "t.toml"
    path.write_text(bad.replace("chunk_size = 2", "chunk_size = 1_000_000_000"))
    assert cli_main([str(path), "--out", str(out), "--no-progress"]) == 2
    assert (
        "sweep.chunk_size: one chunk of 1,000,000,000 runs" in capsys.readouterr().err
    )
    assert not out.exists()
    # A start stopped before its first chunk (a manifest, no chunk): a fresh start
    # with the corrected file is not refused.
    path.write_text(bad)
    sw = load_sweep(path)
    store.prepare_output(sw, out, False, {})
    assert cli_main([str(path), "--out", str(out), "--no-progress"]) == 0
    assert (out / "results.csv").exists()
    with pytest.raises(ConfigError, match="pass --resume"):
        store.prepare_output(sw, out, False, {})


# ------------------------------------------- kill / interrupt / resume and export (CLI)
@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The smoke sweep run uninterrupted through ``python -m ttavo_jax.cli sweep``."""
    out = tmp_path_factory.mktemp("smoke") / "full"
    proc = run_cli("sweep", str(SMOKE), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def start_and_stop(out: Path, sig: int) -> subprocess.Popen:
    """Start the smoke sweep into ``out``; send ``sig`` after its first chunk."""
    proc = subprocess.Popen(
        cli_command("sweep", str(SMOKE), "--out", str(out), "--no-progress"),
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 300
    try:
        while not list((out / "chunks").glob("chunk-*.npz")):
            assert proc.poll() is None, "sweep ended before its first chunk"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(proc.pid, sig)
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc


def assert_resumes_to(out: Path, reference: Path) -> None:
    done = list((out / "chunks").glob("chunk-*.npz"))
    total = len(list((reference / "chunks").glob("chunk-*.npz")))
    assert 1 <= len(done) < total and not (out / "results.csv").exists()
    assert not list(out.rglob("*.tmp"))  # no half-written file left
    resumed = run_cli("sweep", str(SMOKE), "--out", str(out), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert (out / "results.csv").read_bytes() == (
        reference / "results.csv"
    ).read_bytes()
    with np.load(out / "results.npz") as a, np.load(reference / "results.npz") as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert (out / "report.md").read_text() == (reference / "report.md").read_text()


@pytest.mark.slow
def test_kill_and_resume_gives_byte_identical_results(smoke_run, tmp_path):
    proc = start_and_stop(tmp_path / "killed", signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    assert_resumes_to(tmp_path / "killed", smoke_run)


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_chunks_and_resumes(smoke_run, tmp_path):
    proc = start_and_stop(tmp_path / "interrupted", signal.SIGINT)
    err = proc.stderr.read()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "interrupted" and "Traceback" not in err
    assert_resumes_to(tmp_path / "interrupted", smoke_run)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_results_csv_is_tidy_and_complete(smoke_run):
    rows = read_csv(smoke_run / "results.csv")
    sw = load_sweep(SMOKE)
    assert len(rows) == len(sw.points) * sw.scenarios
    assert [(int(r["point"]), int(r["scenario"])) for r in rows] == [
        (j, s) for j in range(len(sw.points)) for s in range(sw.scenarios)
    ]
    header = set(rows[0])
    expected = {
        "label", "planner", "model", "risk_screening", "emergency", "tether_constraint",
        "recovery_guard", "encounter", "n_vessels", "type_1", "length_1", "beam_1",
        "draft_1", "speed_1", "miss_distance_1", "cpa_time_1", "safe", "d_bd_min",
        "m_tet_min", "tether_length_max", "release_time", "emergency_steps",
        "hull_clearance_min", "tracking_error_mean", "tracking_error_max", "d_bd_min_1",
        "d_bd_min_2", "failure",
        *("param_" + k for k in PARAM_KEYS if k not in RH_PARAM_KEYS),
    }  # fmt: skip
    assert expected <= header
    assert not {"param_" + k for k in RH_PARAM_KEYS} & header  # no rh-search point
    for r in rows:
        safe = float(r["d_bd_min"]) > 0 and float(r["m_tet_min"]) > 0
        assert r["safe"] == ("1" if safe else "0")
        assert (r["failure"] == "") == safe
        if r["n_vessels"] == "1":
            assert r["type_2"] == "" and r["d_bd_min_2"] == ""
    assert {r["param_release_threshold"] for r in rows} == {"0.9", "0.8"}
    text = (smoke_run / "report.md").read_text()
    for section in (
        "## Headline",
        "## How safe is the published method?",
        "## Which extension fixes which failure?",
        "## Per encounter type",
    ):
        assert section in text
    (timing,) = json.loads((smoke_run / "timing.json").read_text())["sessions"]
    assert len(timing["groups"]) == 2 and all(
        g["compile_s"] > 0 for g in timing["groups"]
    )
    summary = json.loads((smoke_run / "summary.json").read_text())
    assert [p["label"] for p in summary["points"]] == [p.label for p in sw.points]


METRICS_FLOAT = (
    "d_bd_min",
    "m_tet_min",
    "tether_length_max",
    "release_time",
    "hull_clearance_min",
    "tracking_error_mean",
    "tracking_error_max",
)


@pytest.mark.slow
def test_export_then_simulate_reproduces_the_metrics(smoke_run, tmp_path):
    rows = {
        (int(r["point"]), int(r["scenario"])): r
        for r in read_csv(smoke_run / "results.csv")
    }
    sw = load_sweep(SMOKE)
    cases = [(0, 1), (1, 4), (2, 6)]  # tta-vo, basic-vo, the narrow-window point
    files = [tmp_path / f"s{index}-p{point}.toml" for point, index in cases]
    # `ttavo sweep --export` then `ttavo simulate`, through the CLI's entry point (one
    # process for all, to compile the generator once).
    script = (
        "import sys\nfrom ttavo_jax.cli import main\n"
        f"cases = {[(p, i, str(f)) for (p, i), f in zip(cases, files, strict=True)]}\n"
        "for point, index, f in cases:\n"
        f"    assert main(['sweep', {str(SMOKE)!r}, '--export', str(index),\n"
        "                 '--point', str(point), '--out', f]) == 0\n"
        "for _, _, f in cases:\n"
        "    assert main(['simulate', f, '--out', f + '.npz']) == 0\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    text = files[0].read_text()
    assert text.startswith("# Exported from sweep 'smoke'") and "[[obstacle]]" in text
    f32 = np.float32
    for (point, index), path in zip(cases, files, strict=True):
        with np.load(str(path) + ".npz") as f:
            metrics = json.loads(str(f["metrics"]))
        row = rows[(point, index)]
        assert row["label"] == sw.points[point].label
        for key in METRICS_FLOAT:
            assert f32(metrics[key]) == f32(float(row[key])), (point, index, key)
        assert metrics["emergency_steps"] == int(row["emergency_steps"])
        assert metrics["safe"] == (row["safe"] == "1")
        per = metrics["d_bd_min_per_obstacle"]
        assert len(per) == int(row["n_vessels"])
        for i, v in enumerate(per):
            assert f32(v) == f32(float(row[f"d_bd_min_{i + 1}"]))
