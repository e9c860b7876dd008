"""Scale-out (issue 8): the same results on 1 or 2 devices and on 1 or 2 processes.

Every run is a subprocess: ``XLA_FLAGS`` (the CPU device count) must be set before JAX
starts, and ``jax.distributed`` is once per process. The sweep is tiny (one static
combination, 4 chunks of 3 runs, 80 steps, float32): compilation dominates, so the runs
share a persistent compilation cache (a temporary directory) and only the first run of
each device configuration compiles; the others load the same executables.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from fast_compile import xla_flags
from sweep_data import cli_main

from ttavo_jax.config.sweep import load_sweep
from ttavo_jax.sim import sharding

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT = 240  # s, per subprocess (a hung barrier must not hang the suite)

# One static combination (weight_speed is traced), 2 points × 6 scenarios in chunks of
# 3: 4 chunks, so 2 waves on 2 devices and 2 chunks per process. Close encounters
# (miss distance ≤ 4 m) so that the planner evades.
SWEEP = textwrap.dedent(
    """
    [sweep]
    name = "shard"
    scenarios = 6
    seed = 3
    duration = 8.0
    dt = 0.1
    chunk_size = 3
    capacity = 2

    [generator]
    vessels = [1, 2]
    miss_distance = [0.0, 4.0]
    cpa_time = [3.0, 6.0]
    start_distance = 6.0
    noise_position_std = [0.0, 0.3]

    [params]
    heading_samples = 16
    speed_samples = 3
    boundary_samples = 12
    depth_layers = 2

    [[grid]]
    planner = "tta-vo"
    weight_speed = [1.0, 0.5]
    """
)
N_CHUNKS = 4


def environment(devices: int | None, cache: Path) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("TTAVO_", "JAX_", "XLA_"))
    }
    env.update(
        PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache)
    )
    if devices is not None:
        env["XLA_FLAGS"] = xla_flags(
            f"--xla_force_host_platform_device_count={devices}"
        )
    return env


def sweep_cmd(path: Path, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "ttavo_jax.cli", "sweep", str(path), "--out",
            str(out), "--no-progress", *args]  # fmt: skip


def run(cmd: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=TIMEOUT
    )
    assert proc.returncode == 0, proc.stderr
    return proc


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_processes(cmds: list[list[str]], cache: Path) -> list[tuple[int, str]]:
    """Start the processes of one multi-process run; (exit code, stderr + stdout)
    each (the closing line is on stdout, the other processes' on stderr)."""
    env = environment(None, cache)  # one CPU device per process
    procs = [
        subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for cmd in cmds
    ]
    deadline = time.monotonic() + TIMEOUT
    results = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
            results.append((proc.returncode, err + out))
    finally:
        for proc in procs:
            if proc.poll() is None:  # blocked in jax.distributed: SIGTERM is ignored
                proc.kill()
                proc.wait()
    return results


def two_processes(
    path: Path, outs: list[Path], cache: Path, *args: str
) -> list[tuple[int, str]]:
    port = free_port()
    return run_processes(
        [
            sweep_cmd(path, out, "--coordinator", f"127.0.0.1:{port}",
                      "--num-processes", "2", "--process-id", str(i), *args)
            for i, out in enumerate(outs)
        ],
        cache,
    )  # fmt: skip


def assert_same_results(a: Path, b: Path) -> None:
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()
    with np.load(a / "results.npz") as x, np.load(b / "results.npz") as y:
        assert x.files == y.files
        for key in x.files:
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)
    # The same report; its provenance footer names each run's own XLA flags.
    body = [(x / "report.md").read_text().split("\n---\n")[0] for x in (a, b)]
    assert body[0] == body[1]


def last_session(out: Path) -> dict:
    return json.loads((out / "timing.json").read_text())["sessions"][-1]


def drop(out: Path, chunks: list[int]) -> None:
    """A run interrupted before these chunks (and before the merged outputs)."""
    for c in chunks:
        (out / "chunks" / f"chunk-00-{c:05d}.npz").unlink()
    (out / "results.csv").unlink()


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """The subprocesses' persistent compilation cache."""
    return tmp_path_factory.mktemp("jax-cache")


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sharding") / "shard.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def one_device(sweep_file, cache) -> Path:
    """The reference: one process, one device (of two)."""
    out = sweep_file.parent / "one-device"
    run(sweep_cmd(sweep_file, out, "--devices", "1"), environment(2, cache))
    session = last_session(out)
    assert session["devices"] == ["cpu:0"] and session["num_processes"] == 1
    return out


@pytest.mark.slow
def test_two_devices_give_byte_identical_results(
    sweep_file, one_device, cache, tmp_path
):
    out = tmp_path / "two-devices"
    proc = run(sweep_cmd(sweep_file, out), environment(2, cache))  # all devices
    assert "on 1 process(es) × 2 device(s)" in proc.stdout
    assert_same_results(one_device, out)
    (group,) = last_session(out)["groups"]
    assert last_session(out)["devices"] == ["cpu:0", "cpu:1"]
    # One trace of the chunk function; one executable per device, whatever the
    # chunk count.
    assert (group["chunks"], group["traces"], group["compilations"]) == (N_CHUNKS, 1, 2)
    # The device count is not part of the configuration: the same manifest.
    assert (out / "sweep.json").read_text() == (one_device / "sweep.json").read_text()


@pytest.mark.slow
def test_resume_on_two_devices_a_sweep_started_on_one(
    sweep_file, one_device, cache, tmp_path
):
    out = tmp_path / "resumed"
    shutil.copytree(one_device, out)
    drop(out, [1, 2])
    run(sweep_cmd(sweep_file, out, "--resume", "--devices", "2"), environment(2, cache))
    assert_same_results(one_device, out)
    session = last_session(out)
    assert session["runs_stored"] == 6 and session["groups"][0]["chunks"] == 2


@pytest.mark.slow
def test_two_processes_give_byte_identical_results_and_resume(
    sweep_file, one_device, cache, tmp_path
):
    out = tmp_path / "two-processes"
    (code0, err0), (code1, err1) = two_processes(sweep_file, [out, out], cache)
    assert code0 == 0 and code1 == 0, err0 + err1
    assert "on 2 process(es) × 1 device(s)" in err0
    assert "process 1 of 2 done; process 0 writes the results" in err1
    assert_same_results(one_device, out)
    session = last_session(out)  # written by process 0, with process 1's timing
    assert session["num_processes"] == 2 and session["groups"][0]["chunks"] == 2
    assert session["processes"][0]["process_id"] == 1
    assert session["processes"][0]["groups"][0]["chunks"] == 2
    # Each process resumes its own share: chunk 0 is process 0's, chunk 3 process 1's.
    drop(out, [0, 3])
    (code0, err0), (code1, err1) = two_processes(
        sweep_file, [out, out], cache, "--resume"
    )
    assert code0 == 0 and code1 == 0, err0 + err1
    assert_same_results(one_device, out)
    session = last_session(out)
    assert session["groups"][0]["chunks"] == 1 and session["runs_stored"] == 3
    assert session["processes"][0]["groups"][0]["chunks"] == 1


@pytest.mark.slow
def test_a_failing_process_stops_the_others(sweep_file, cache, tmp_path):
    # Process 1 resolves another sweep (seed): it refuses, process 0 stops too.
    other = tmp_path / "other.toml"
    other.write_text(SWEEP.replace("seed = 3", "seed = 4"))
    out = tmp_path / "mismatch"
    t0 = time.monotonic()
    port = free_port()
    flags = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    (code0, err0), (code1, err1) = run_processes(
        [
            sweep_cmd(sweep_file, out, *flags, "--process-id", "0"),
            sweep_cmd(other, out, *flags, "--process-id", "1"),
        ],
        cache,
    )
    assert code1 == 2 and "process 0 stored hash" in err1
    assert code0 == 1 and "error: process 1 failed:" in err0 and "config_hash" in err0
    # A process that does not see process 0's DIR (no shared filesystem) refuses.
    (code0, err0), (code1, err1) = two_processes(
        sweep_file, [tmp_path / "here", tmp_path / "elsewhere"], cache
    )
    assert code1 == 2 and "every process needs DIR on one shared filesystem" in err1
    assert code0 == 1 and "process 1 failed" in err0
    assert not (tmp_path / "here" / "results.csv").exists()
    assert time.monotonic() - t0 < 120  # no barrier waited for a timeout


# ---------------------------------------------------------- settings (no computation)
def test_command_line_and_environment_errors(sweep_file, tmp_path, capsys, monkeypatch):
    for var in ("TTAVO_COORDINATOR", "TTAVO_NUM_PROCESSES", "TTAVO_PROCESS_ID",
                "TTAVO_DISTRIBUTED", "JAX_COORDINATOR_ADDRESS",
                "SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE"):  # fmt: skip
        monkeypatch.delenv(var, raising=False)
    out = str(tmp_path / "out")
    cases = [
        (["--devices", "0"], "command line: --devices: must be ≥ 1, got 0"),
        (["--devices", "9"], "command line: --devices: must be in 1..1, got 9"),
        (["--num-processes", "2"], "--num-processes/--process-id need --coordinator"),
        (["--coordinator", "localhost"], "--coordinator: expected HOST:PORT"),
        (
            [
                "--coordinator",
                "localhost:1",
                "--num-processes",
                "2",
                "--process-id",
                "2",
            ],
            "--process-id: must be < --num-processes (2), got 2",
        ),  # fmt: skip
        (["--coordinator", "h:1", "--num-processes", "0"], "--num-processes: must"),
    ]
    for args, message in cases:
        assert cli_main([str(sweep_file), "--out", out, *args]) == 2, args
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (args, err)
    monkeypatch.setenv("TTAVO_NUM_PROCESSES", "two")
    assert cli_main([str(sweep_file), "--out", out]) == 2
    assert "TTAVO_NUM_PROCESSES: expected an integer, got 'two'" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_distributed_settings_sources(monkeypatch):
    for var in ("TTAVO_COORDINATOR", "TTAVO_NUM_PROCESSES", "TTAVO_PROCESS_ID",
                "TTAVO_DISTRIBUTED", "JAX_COORDINATOR_ADDRESS",
                "SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE"):  # fmt: skip
        monkeypatch.delenv(var, raising=False)
    settings = sharding.distributed_settings
    assert settings() == (None, None, None, "none")
    monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "1")  # a one-task step: one process
    assert settings()[3] == "none"
    monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "4")
    assert settings()[3] == "cluster"  # jax.distributed detects the rest
    monkeypatch.setenv("TTAVO_DISTRIBUTED", "0")  # … unless turned off
    assert settings()[3] == "none"
    monkeypatch.delenv("TTAVO_DISTRIBUTED")
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    assert settings()[3] == "jax"
    monkeypatch.setenv("TTAVO_COORDINATOR", "10.0.0.2:1234")
    monkeypatch.setenv("TTAVO_NUM_PROCESSES", "4")
    monkeypatch.setenv("TTAVO_PROCESS_ID", "3")
    assert settings() == ("10.0.0.2:1234", 4, 3, "explicit")
    # Arguments win over the variables.
    assert settings("h:9", 2, 1) == ("h:9", 2, 1, "explicit")
    # One process: barriers return at once, every chunk is ours.
    assert sharding.barrier("x", "v") == ["v"] and sharding.my_chunks(3) == [0, 1, 2]


def test_the_device_count_is_not_in_the_config_hash(sweep_file):
    canonical = json.dumps(load_sweep(sweep_file).canonical())
    assert "device" not in canonical and "process" not in canonical
