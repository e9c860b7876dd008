"""The Ctrl-C harness: a ``ttavo`` command interrupted at chosen moments.

:func:`check_command` runs one command uninterrupted twice (cache cold, then warm:
the timings and which outputs are byte-reproducible), then once per moment with
SIGINT sent at that time after the start, the compilation cache cold (a fresh folder:
the run compiles and writes entries), warm or off, in turn. Each interrupted run must
exit 130 with ``interrupted`` as its one last line of stderr (after what the
command printed before, such as bench's progress lines), leave no temporary file and
only whole files (and whole cache entries); a resumable command (``--resume``) is
then resumed and must give the reference bytes. A moment after the command's end is
allowed (the run then exits 0 as usual) but at least half of them must interrupt.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from fast_compile import xla_flags

ROOT = Path(__file__).resolve().parents[2]
MODES = ("cold", "warm", "off")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PROBLEMS = ("traceback", "exception", "segmentation", "warning:", "error:")
RETRIES = 3  # tries of a moment that came too late (check_command's retry_early)


@dataclasses.dataclass(frozen=True)
class Command:
    """One command of the harness.

    Attributes:
        name: a label.
        files: input files written into the work folder (name → text).
        argv: the arguments after ``ttavo``, ``{out}`` standing for the output folder
            (relative to the work folder, the command's working directory).
        resume: the arguments that continue an interrupted run (None: none).
        reproducible: outputs that must be byte-identical between runs.
    """

    name: str
    files: dict[str, str]
    argv: tuple[str, ...]
    resume: tuple[str, ...] | None = None
    reproducible: tuple[str, ...] = ()


def _env(mode: str, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
    env.update(
        PYTHONPATH=str(ROOT),
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=xla_flags(),
        TTAVO_CACHE_DIR=str(cache),
    )
    env.pop("TTAVO_NO_CACHE", None)
    if mode == "off":
        env["TTAVO_NO_CACHE"] = "1"
    return env


def _argv(args: Sequence[str], out: str) -> list[str]:
    return [sys.executable, "-m", "ttavo_jax.cli", *(a.format(out=out) for a in args)]


def _run(cmd: Command, work: Path, env, args=None, stop_at: float | None = None):
    """Run the command in ``work`` (SIGINT at ``stop_at`` s); (code, stderr, s)."""
    (work / "out").mkdir(parents=True, exist_ok=True)
    for name, text in cmd.files.items():
        (work / name).write_text(text)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        _argv(args or cmd.argv, "out"),
        cwd=work,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        if stop_at is not None:
            try:
                proc.wait(timeout=stop_at)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err, time.monotonic() - t0


def boot_seconds() -> float:
    """How long Python takes to reach the launcher (before it, Python's own
    SIGINT behaviour applies): the lower end of the moments."""
    t0 = time.monotonic()
    subprocess.run(
        [sys.executable, "-c", "import ttavo_jax.cli.launch"],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        check=True,
    )
    return time.monotonic() - t0


def assert_whole(path: Path) -> None:
    """``path`` is a complete file of its kind (npz, png, json, text)."""
    data = path.read_bytes()
    if path.suffix == ".npz":
        with zipfile.ZipFile(path) as z:
            assert z.testzip() is None, path
        with np.load(path, allow_pickle=False) as f:
            for key in f.files:
                f[key]
    elif path.suffix == ".png":
        assert data.startswith(PNG_SIGNATURE) and data[-8:-4] == b"IEND", path
    elif path.suffix == ".json":
        json.loads(data)
    elif path.suffix in (".csv", ".md", ".toml", ".txt"):
        assert data.decode().endswith("\n"), path


def assert_no_partial_files(out: Path) -> None:
    for path in out.rglob("*"):
        assert not path.name.endswith(".tmp"), f"left behind: {path}"
        if path.is_file():
            assert_whole(path)


def assert_cache_entries_whole(cache: Path) -> None:
    from jax._src.compilation_cache import decompress_executable

    for path in cache.rglob("*-cache"):
        decompress_executable(path.read_bytes())  # raises on a truncated entry


def _same_bytes(a: Path, b: Path, names: Sequence[str]) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def check_command(
    cmd: Command,
    tmp: Path,
    moments: Sequence[float],
    modes: Sequence[str] = MODES,
    retry_early: bool = False,
):
    """Interrupt ``cmd`` at ``moments`` (fractions of its uninterrupted duration,
    0 → the launcher's start) and check every run; returns the record per moment.

    With ``retry_early``, a moment that came after the run's end (exit 0) is tried
    again up to :data:`RETRIES` times, each half as late: the suite's few moments
    must each interrupt, whatever the machine's load does to the run's duration.
    """
    shared = tmp / "cache"
    code, err, cold_s = _run(cmd, tmp / "reference", _env("cold", shared))
    assert code == 0, err
    reference = tmp / "reference" / "out"
    durations = {"cold": cold_s, "off": cold_s}
    if "warm" in modes:
        code, err, durations["warm"] = _run(cmd, tmp / "warm", _env("warm", shared))
        assert code == 0, err
        _same_bytes(tmp / "warm" / "out", reference, cmd.reproducible)
    boot = boot_seconds()
    records = []
    for i, fraction in enumerate(moments):
        mode = modes[i % len(modes)]
        cache = tmp / f"cache-{i}" if mode == "cold" else shared
        env = _env(mode, cache)
        at = boot + fraction * max(durations[mode] - boot, 0.0)
        work = tmp / f"moment-{i}"
        for _ in range(RETRIES + 1):
            shutil.rmtree(work, ignore_errors=True)
            code, err, seconds = _run(cmd, work, env, stop_at=at)
            where = f"{cmd.name} interrupted at {at:.2f} s ({mode} cache)"
            assert "Traceback" not in err and "Segmentation" not in err, (where, err)
            if code != 0 or not retry_early:
                break
            # The run was over before the moment (this run was faster than the
            # reference, e.g. on a machine whose load dropped): try half as late.
            at = boot + 0.5 * (at - boot)
        records.append((round(at, 2), mode, code, round(seconds, 2)))
        if code == 0:  # the run was over before the moment
            continue
        # What the command printed before (bench's progress lines), then one line.
        lines = err.splitlines()
        assert code == 130 and lines[-1:] == ["interrupted"], (where, code, err)
        assert lines.count("interrupted") == 1 and err.endswith("\n"), (where, err)
        assert not any(w in err.lower() for w in PROBLEMS), (where, err)
        assert_no_partial_files(work)
        assert_cache_entries_whole(cache)
        if cmd.resume is not None:
            code, err, _ = _run(cmd, work, env, args=cmd.resume)
            assert code == 0 and "warning" not in err.lower(), (where, err)
            _same_bytes(work / "out", reference, cmd.reproducible)
    stopped = sum(1 for r in records if r[2] == 130)
    assert stopped >= len(moments) / 2, records
    return records
