"""ttavo_jax.runtime: the determinism flag and the provenance record."""

from __future__ import annotations

import json
import warnings

import pytest

from ttavo_jax import runtime


@pytest.mark.parametrize(
    "env, expected",
    [
        ({}, "--xla_cpu_max_isa=AVX"),
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
         "--xla_force_host_platform_device_count=2 --xla_cpu_max_isa=AVX"),
        ({"XLA_FLAGS": "--xla_cpu_max_isa=SSE4_2"}, "--xla_cpu_max_isa=SSE4_2"),
        ({"TTAVO_ALLOW_FMA": "1"}, None),
    ],
)  # fmt: skip
def test_deterministic_cpu(monkeypatch, env, expected):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv("TTAVO_ALLOW_FMA", raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setattr(runtime, "_backend_started", lambda: False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        runtime.deterministic_cpu()
    import os

    assert os.environ.get("XLA_FLAGS") == expected


def test_deterministic_cpu_too_late_warns(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv("TTAVO_ALLOW_FMA", raising=False)
    monkeypatch.setattr(runtime, "_backend_started", lambda: True)
    with pytest.warns(RuntimeWarning, match="after JAX started"):
        runtime.deterministic_cpu()


def test_determinism_names_the_choice(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX")
    assert runtime.determinism() == "avx"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2")
    assert runtime.determinism() == "xla_cpu_max_isa=AVX2"
    monkeypatch.setenv("XLA_FLAGS", "")
    assert runtime.determinism() == "fma-allowed"


def test_provenance_is_json_and_complete():
    import jax
    import numpy as np

    import ttavo_jax

    record = runtime.provenance()
    assert json.loads(json.dumps(record)) == record
    assert record["ttavo_jax"] == ttavo_jax.__version__
    assert record["jax"] == jax.__version__ and record["numpy"] == np.__version__
    assert record["python"].count(".") == 2
    assert record["device"].startswith("cpu:") and record["device_count"] >= 1
    commit = record["git_commit"]
    assert commit is None or len(commit.removesuffix("+dirty")) == 40
    for key in ("xla_flags", "determinism", "platform", "jaxlib"):
        assert key in record
