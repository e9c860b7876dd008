"""The ``ttavo`` command's persistent compilation cache
(``runtime.compilation_cache_dir``): its folder's key, and a second run that hits it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jaxlib
import pytest
from cli_data import ROOT, replace, run_cli, write
from fast_compile import xla_flags

from ttavo_jax import runtime

BASE = {"TTAVO_CACHE_DIR": "/c", "XLA_FLAGS": "--xla_cpu_max_isa=AVX"}


def test_the_folder_names_the_versions_and_the_settings(monkeypatch):
    folder = runtime.compilation_cache_dir(BASE)
    assert folder.parent == Path("/c")
    parts = folder.name.split("-")
    assert parts[:5] == [
        "jax",
        runtime._distribution_version("ttavo_jax"),
        f"jax{jax.__version__}",
        f"jaxlib{jaxlib.__version__}",
        "x32",
    ]
    # Every setting that may change the stored executables changes the folder.
    variants = [
        BASE,
        {**BASE, "XLA_FLAGS": ""},
        {**BASE, "XLA_FLAGS": BASE["XLA_FLAGS"] + " --xla_cpu_enable_fast_math=true"},
        {**BASE, "JAX_ENABLE_X64": "1"},
    ]
    names = {runtime.compilation_cache_dir(env).name for env in variants}
    assert len(names) == len(variants)
    assert "-x64-" in runtime.compilation_cache_dir(variants[-1]).name
    with monkeypatch.context() as m:
        m.setattr(runtime, "_distribution_version", lambda name: "9.9")
        assert runtime.compilation_cache_dir(BASE).name not in names
    with monkeypatch.context() as m:
        m.setattr(runtime, "_cpu_identity", lambda: "another machine")
        assert runtime.compilation_cache_dir(BASE).name not in names
    assert runtime.compilation_cache_dir(BASE).name in names


def test_where_the_folder_is_and_how_to_turn_it_off():
    home = Path.home() / ".cache" / "ttavo_jax"
    assert runtime.compilation_cache_dir({}).parent == home
    xdg = runtime.compilation_cache_dir({"XDG_CACHE_HOME": "/x"})
    assert xdg.parent == Path("/x/ttavo_jax")
    assert runtime.compilation_cache_dir({**BASE, "TTAVO_NO_CACHE": "1"}) is None
    assert runtime.compilation_cache_dir({**BASE, "TTAVO_NO_CACHE": "0"}) is not None


def test_main_in_a_process_leaves_the_cache_alone(capsys, monkeypatch):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    before = jax.config.jax_compilation_cache_dir
    code, out, _ = run_cli(capsys, "simulate", "--list")
    assert code == 0 and out
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ
    assert jax.config.jax_compilation_cache_dir == before


@pytest.mark.slow
def test_a_second_run_compiles_nothing(tmp_path):
    """The first ``ttavo simulate`` fills the cache, the second only reads it."""
    scenario = write(tmp_path, replace("duration = 40.0", "duration = 5.0"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
    env.update(
        PYTHONPATH=str(ROOT),
        TTAVO_CACHE_DIR=str(tmp_path / "cache"),
        XLA_FLAGS=xla_flags(),
    )
    env.pop("TTAVO_NO_CACHE", None)

    def simulate(**extra):
        proc = subprocess.run(
            [sys.executable, "-m", "ttavo_jax.cli", "simulate", str(scenario)]
            + ["--json", "--out", str(tmp_path / "t.npz")],
            capture_output=True,
            text=True,
            env={**env, **extra},
            cwd=tmp_path,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        assert "cache" not in proc.stderr.lower(), proc.stderr  # no cache warning
        files = sorted(p for p in (tmp_path / "cache").rglob("*") if p.is_file())
        metrics = json.loads(proc.stdout)
        metrics.pop("wall_s")
        return metrics, files

    first, files = simulate()
    (folder,) = (tmp_path / "cache").iterdir()
    assert folder.name == runtime.compilation_cache_dir(env).name and files
    second, again = simulate()
    assert again == files and second == first
    off, untouched = simulate(TTAVO_NO_CACHE="1")
    assert untouched == files and off == first
