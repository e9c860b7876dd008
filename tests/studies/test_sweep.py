"""Sweeps: file validation, one compilation per static combination, kill/resume,
config-hash refusal, export → simulate equality, report statistics."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ttavo_jax import report, sweep
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
from ttavo_jax.core.metrics import run_metrics_dict
from ttavo_jax.sweep import DEFAULT_SWEEP_TOML, cli_main, load_sweep
from ttavo_jax.core.types import PARAM_KEYS

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "sweeps" / "smoke.toml"
# Subprocesses run without FMA instructions: XLA CPU contracts a·b + c into FMAs in
# vectorised loops, so float results depend (by ulps) on the batch size; without FMA
# a sweep's batched run and `ttavo simulate`'s batch of one agree bit for bit.
ENV = {
    **os.environ,
    "PYTHONPATH": str(ROOT),
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": "--xla_cpu_max_isa=AVX",
}

# A sweep small enough to run in-process in a few seconds per static combination.
TINY = """
[sweep]
name = "tiny"
scenarios = {scenarios}
seed = {seed}
duration = 1.0
dt = 0.1
chunk_size = {chunk}
dtype = "float64"         # the test process runs with jax_enable_x64 (conftest)

[generator]
vessels = [1, 2]
cpa_time = [2.0, 4.0]
start_distance = 5.0

[params]
heading_samples = 12
speed_samples = 3
boundary_samples = 8
depth_layers = 2
"""


def tiny(tmp_path: Path, grid: str, scenarios=3, seed=0, chunk=2, name="t.toml"):
    path = tmp_path / name
    text = TINY.format(scenarios=scenarios, seed=seed, chunk=chunk) + textwrap.dedent(
        grid
    )
    path.write_text(text)
    return path


def run_cli(*args: str, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ttavo_jax.cli", *args],
        cwd=cwd or ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )


# --------------------------------------------------------------------------- statistics
def test_wilson_interval_hand_values():
    # 8/10 at z = 1.96: centre (0.8 + 0.19208)/1.38416, half 1.96/1.38416·√(0.016 +
    # 0.009604) — computed by hand: [0.4902, 0.9433].
    lo, hi = report.wilson_interval(8, 10, 1.96)
    assert lo == pytest.approx(0.490161, abs=1e-5)
    assert hi == pytest.approx(0.943318, abs=1e-5)
    lo, hi = report.wilson_interval(0, 10, 1.96)  # [0, z²/(n + z²)]
    assert lo == 0.0 and hi == pytest.approx(1.96**2 / (10 + 1.96**2), abs=1e-9)
    lo, hi = report.wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(
        1 - 1.959963984540054**2 / (10 + 3.8415), 1e-3
    )
    assert all(math.isnan(x) for x in report.wilson_interval(0, 0))


def test_mcnemar_exact():
    assert report.mcnemar_exact(0, 0) == 1.0
    assert report.mcnemar_exact(5, 0) == pytest.approx(2 / 32)
    assert report.mcnemar_exact(3, 3) == 1.0
    assert report.mcnemar_exact(1, 9) == report.mcnemar_exact(9, 1)
    assert report.mcnemar_exact(1, 9) == pytest.approx(2 * 11 / 1024)


def synthetic_inputs() -> report.ReportInputs:
    """Reference fails 4 runs (2 domain, 2 tether); 'fix' repairs the tether ones."""
    n = 10
    base = {**report.PAPER_SETTINGS}
    fix = {**base, "tether_constraint": "soft"}
    variant = {**base, "planner": "basic-vo"}
    d_bd = np.ones((3, n))
    m_tet = np.ones((3, n))
    d_bd[0, :2] = -1.0
    m_tet[0, 2:4] = -1.0
    d_bd[1, :2] = -1.0
    d_bd[2, :6] = -2.0
    safe = (d_bd > 0) & (m_tet > 0)
    enc = [ENCOUNTER_TYPES[i % 5] for i in range(n)]
    return report.ReportInputs(
        name="synthetic",
        n_scenarios=n,
        duration=10.0,
        dt=0.1,
        labels=["tta-vo", "tta-vo+soft-tether", "basic-vo"],
        settings=[base, fix, variant],
        swept=["planner", "tether_constraint"],
        safe=safe,
        d_bd_min=d_bd,
        m_tet_min=m_tet,
        emergency_steps=np.zeros((3, n), int),
        release_time=np.zeros((3, n)),
        tracking_error_mean=np.ones((3, n)),
        hull_clearance_min=np.ones((3, n)),
        encounter=enc,
        critical_type=np.array([enc] * 3),
        n_vessels=np.ones(n, int),
    )


def test_report_prose_is_generated_from_the_numbers(tmp_path):
    inputs = synthetic_inputs()
    assert report.reference_point(inputs) == 0
    stats = report.point_stats(inputs)
    assert (stats[0].safe, stats[0].domain_failures, stats[0].tether_failures) == (
        6,
        2,
        2,
    )
    pr = report.paired(inputs, 0, 1)
    assert (pr.fixed, pr.broken, pr.tether_fixed, pr.domain_fixed) == (2, 0, 2, 0)
    report.write_report(tmp_path, inputs)
    text = (tmp_path / "report.md").read_text()
    assert (
        "The published method (`tta-vo` with the paper's parameters) is safe in 6 of 10"
        in text
    )
    assert "makes 2 of the reference's unsafe runs safe and 0 safe runs unsafe" in text
    assert "failures (taut tether) are removed mostly by `tta-vo+soft-tether`" in text
    assert "No single change reduces the tether-domain failures." in text
    assert "`basic-vo`: **40.0 %**" in text
    for png in (
        "safe_rate",
        "failure_modes",
        "d_bd_min",
        "m_tet_min",
        "encounter_types",
    ):
        assert (tmp_path / f"{png}.png").stat().st_size > 1000


# ------------------------------------------------------------------------- sweep files
def test_default_sweep_file_mirrors_the_builtin():
    assert (ROOT / "sweeps" / "default.toml").read_text() == DEFAULT_SWEEP_TOML
    sw = load_sweep(None)
    assert sw.scenarios >= 1000 and sw.generator.encounter == ENCOUNTER_TYPES
    labels = [p.label for p in sw.points]
    assert labels == [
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
    assert len(sw.groups()) == 8  # weight_speed is traced: it shares tta-vo's group
    assert sw.points[0].file_params() == {}
    # The file and the built-in resolve to the same sweep (same hash).
    assert load_sweep(ROOT / "sweeps" / "default.toml").config_hash == sw.config_hash


def test_example_sweep_files_are_valid():
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        if path.read_text().lstrip().startswith("[tune]") or "\n[tune]" in path.read_text():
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


HEAD = "[sweep]\nscenarios = 2\nduration = 1.0\ndt = 0.1\n"
BAD_CASES = [
    ("[sweep]\nduration = 1.0\ndt = 0.1\n", "sweep.scenarios", "missing"),
    (
        '[sweep]\nscenarios = "ten"\nduration = 1.0\ndt = 0.1\n',
        "sweep.scenarios",
        "integer",
    ),
    (
        HEAD + "colour = 1\n",
        "sweep.colour",
        "unknown",
    ),
    ("[sweep]\nscenarios = 2\nduration = 1.0\ndt = 0.0\n", "sweep.dt", "> 0"),
    (
        HEAD + "dtype = 'float16'\n",
        "sweep.dtype",
        "float32",
    ),
    (
        HEAD + "chunk_size = 0\n",
        "sweep.chunk_size",
        "≥ 1",
    ),
    (
        HEAD + "[generator]\nlength = [30.0, 4.0]\n",
        "generator.length",
        "low 30 > high 4",
    ),
    (
        HEAD + "[generator]\ndraft = [1.0, -1.0]\n",
        "generator.draft[1]",
        "> 0",
    ),
    (
        HEAD + "[generator]\nencounter = 'sideways'\n",
        "generator.encounter",
        "head-on",
    ),
    (
        HEAD + "[generator]\nvessels = [0, 2]\n",
        "generator.vessels[0]",
        "≥ 1",
    ),
    (
        HEAD + "[generator]\nwind = 3\n",
        "generator.wind",
        "unknown",
    ),
    (
        HEAD + "[grid]\nrelease_treshold = 0.8\n",
        "grid.release_treshold",
        "unknown",
    ),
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
    (
        HEAD + "[params]\nspeed_min = 2.0\n",
        "params.speed_min",
        "speed_max",
    ),
    (
        HEAD + "[params]\ntether_length_nominal = 10.0\n",
        "params.tether_length_nominal",
        "depth",
    ),
    (
        HEAD + "[grid]\nheading_side = 'port'\n",
        "grid.heading_side",
        "starboard",
    ),
    (
        HEAD + "[params]\nrecovery_guard = 1\n",
        "params.recovery_guard",
        "boolean",
    ),
    (
        HEAD + "[surprise]\n",
        "surprise",
        "unknown",
    ),
    ("[sweep\nscenarios = 2\n", "(toml syntax)", ""),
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
    assert fragment in err
    assert not (tmp_path / "out").exists()


def test_command_line_errors(tmp_path, capsys):
    assert cli_main([str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: (file): file not found" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--export", "8"]) == 2
    assert "--export: scenario index must be in 0..7" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--export", "0", "--point", "nope"]) == 2
    assert "--point" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--bogus"]) == 2
    assert "error: command line:" in capsys.readouterr().err
    params = tmp_path / "p.toml"
    params.write_text("[params]\nhorizon = -1.0\n")
    assert cli_main([str(SMOKE), "--params", str(params)]) == 2
    assert f"error: {params}: params.horizon: must be > 0" in capsys.readouterr().err


# ------------------------------------------------------------------ execution semantics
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
    before = dict(sweep.TRACE_COUNTS)
    compiled_before = dict(sweep.COMPILE_COUNTS)
    result = sweep.run_sweep(sw, tmp_path / "out", progress=False)
    traces = {k: v - before.get(k, 0) for k, v in sweep.TRACE_COUNTS.items()}
    traces = {k: v for k, v in traces.items() if v}
    compiled = {
        k: v - compiled_before.get(k, 0) for k, v in sweep.COMPILE_COUNTS.items()
    }
    compiled = {k: v for k, v in compiled.items() if v}
    # 3 points × 5 scenarios = 8 chunks for tta-vo, 3 for basic-vo: two traces, and
    # (one device here) two compilations (tests/test_sharding.py: one per device).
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
    from ttavo_jax.sim.encounters import take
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


def test_existing_output_and_config_hash_refusal(tmp_path, capsys):
    grid = "[[grid]]\nplanner = 'basic-vo'\n"
    path = tiny(tmp_path, grid, scenarios=2, chunk=4)
    out = tmp_path / "out"
    assert cli_main([str(path), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    csv = (out / "results.csv").read_bytes()
    stamp = (out / "chunks" / "chunk-00-00000.npz").stat().st_mtime_ns
    # A directory that holds a sweep is never overwritten without --resume.
    assert cli_main([str(path), "--out", str(out), "--no-progress"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    # Resuming a finished sweep recomputes nothing and rewrites identical results.
    assert cli_main([str(path), "--out", str(out), "--resume", "--no-progress"]) == 0
    capsys.readouterr()
    assert (out / "chunks" / "chunk-00-00000.npz").stat().st_mtime_ns == stamp
    assert (out / "results.csv").read_bytes() == csv
    # A different configuration (seed) is refused.
    other = tiny(tmp_path, grid, scenarios=2, chunk=4, seed=1, name="t2.toml")
    assert cli_main([str(other), "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert (
        "config_hash" in err and "refusing to resume a different configuration" in err
    )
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


# ------------------------------------------------ kill / resume and export (CLI level)
@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The smoke sweep run uninterrupted through ``python -m ttavo_jax.cli sweep``."""
    out = tmp_path_factory.mktemp("smoke") / "full"
    proc = run_cli("sweep", str(SMOKE), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_kill_and_resume_gives_byte_identical_results(smoke_run, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ttavo_jax.cli", "sweep", str(SMOKE), "--out", str(out)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 300
    try:
        while not list((out / "chunks").glob("chunk-*.npz")):
            assert proc.poll() is None, "sweep ended before its first chunk"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    done = list((out / "chunks").glob("chunk-*.npz"))
    total = len(list((smoke_run / "chunks").glob("chunk-*.npz")))
    assert 1 <= len(done) < total and not (out / "results.csv").exists()
    resumed = run_cli("sweep", str(SMOKE), "--out", str(out), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert (out / "results.csv").read_bytes() == (
        smoke_run / "results.csv"
    ).read_bytes()
    with np.load(out / "results.npz") as a, np.load(smoke_run / "results.npz") as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert (out / "report.md").read_text() == (smoke_run / "report.md").read_text()


def read_csv(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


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
        "d_bd_min_2", "failure", *("param_" + k for k in PARAM_KEYS),
    }  # fmt: skip
    assert expected <= header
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


METRICS_FLOAT = (
    "d_bd_min",
    "m_tet_min",
    "tether_length_max",
    "release_time",
    "hull_clearance_min",
    "tracking_error_mean",
    "tracking_error_max",
)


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
