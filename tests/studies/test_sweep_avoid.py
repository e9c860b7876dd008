"""Avoidability in sweeps: columns, report, summary, no contradiction, resampling."""

from __future__ import annotations

import csv
import json
import threading

import jax
import numpy as np
import pytest

from ttavo_jax.avoid.classify import AVOIDABLE, UNAVOIDABLE, UNDECIDED
from ttavo_jax.config.sweep import load_sweep
from ttavo_jax.sim import encounters
from ttavo_jax.studies.avoid.batch import classify_batch, in_threads, reconcile
from ttavo_jax.studies.sweep import avoid as sweep_avoid
from ttavo_jax.studies.sweep.engine import run_sweep

SWEEP = """
[sweep]
name = "avsmoke"
scenarios = 6
seed = 3
duration = 40.0
dt = 0.1
chunk_size = 6
avoidability = true

[generator]
encounter = "mix"
vessels = [1, 2]
cpa_time = [15.0, 25.0]
start_distance = 10.0

[params]
heading_samples = 40
speed_samples = 5
boundary_samples = 36
depth_layers = 4

[[grid]]
planner = ["tta-vo", "basic-vo"]
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    root = tmp_path_factory.mktemp("avoid_sweep")
    path = root / "s.toml"
    path.write_text(SWEEP)
    out = root / "out"
    result = run_sweep(load_sweep(path), out, progress=False)
    return result, out


@pytest.mark.slow
def test_columns_summary_and_report(swept):
    result, out = swept
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12
    for col in ("avoidability", "reference_d_bd_min", "reference_m_tet_min"):
        assert col in rows[0]
    classes = {r["avoidability"] for r in rows}
    assert classes <= {AVOIDABLE, UNAVOIDABLE, UNDECIDED}
    summary = json.loads((out / "summary.json").read_text())["avoidability"]
    assert [p["label"] for p in summary["points"]] == ["tta-vo", "basic-vo"]
    assert summary["contradictions"] == 0
    text = (out / "report.md").read_text()
    head = text.index("**Avoidability:**")
    assert head < text.index("## Headline")
    assert "## Could anything have been safe?" in text
    # The same encounter has one class whatever the planner point.
    by_scen = {}
    for r in rows:
        by_scen.setdefault(r["scenario"], set()).add(r["avoidability"])
    assert all(len(v) == 1 for v in by_scen.values())


@pytest.mark.slow
def test_no_planner_safe_encounter_is_other_than_avoidable(swept):
    result, out = swept
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if r["safe"] == "1":
            assert r["avoidability"] == AVOIDABLE
        if r["avoidability"] == AVOIDABLE and r["reference_argument"] != "planner run":
            assert float(r["reference_d_bd_min"]) > 0
            assert float(r["reference_m_tet_min"]) > 0


@pytest.mark.slow
def test_cache_resumes_without_reclassifying(swept, monkeypatch):
    result, out = swept
    calls = []
    monkeypatch.setattr(
        "ttavo_jax.studies.avoid.batch.classify_many",
        lambda *a, **k: calls.append(1) or (_ for _ in ()).throw(AssertionError),
    )
    columns, record = sweep_avoid.sweep_avoidability(result, out)
    assert not calls
    assert columns["avoidability"].shape == (2, 6)


@pytest.mark.slow
def test_blocks_on_threads_give_the_bits_of_one_after_the_other(
    swept, tmp_path, monkeypatch
):
    """Four blocks (the first alone, then two at once) on two threads: the classes,
    margins and arguments of the same blocks one after the other."""
    result, _ = swept
    monkeypatch.setattr("ttavo_jax.studies.avoid.batch.BLOCK", 6)  # the sweep's block
    config, params, model = sweep_avoid._point_physical(result.sweep, 0)
    scen = jax.tree.map(lambda x: np.concatenate([np.asarray(x)] * 4), result.scenarios)
    n_steps = result.sweep.n_steps
    runs = [
        classify_batch(config, params, scen, n_steps, model, threads=t) for t in (2, 1)
    ]
    for key in ("cls", "argument", "d_bd_min", "m_tet_min", "done"):
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=key)
    assert runs[0]["done"].all() and runs[0]["seconds"].min() > 0

    # A Ctrl-C while two blocks run: it waits for the other, keeps it, leaves no
    # thread behind, and the cache resumes to the same bits.
    cache, finished = tmp_path / "avoidability_0.npz", []

    def interrupt_after_the_first_block(k):
        finished.append(k)
        if len(finished) == 2:  # the first of the two blocks on threads
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        classify_batch(config, params, scen, n_steps, model, cache, "d", threads=2,
                       progress=interrupt_after_the_first_block)  # fmt: skip
    assert not [t for t in threading.enumerate() if t.name.startswith("ttavo-classify")]
    with np.load(cache) as f:  # the one in progress was waited for and kept; the
        # last was dropped unless a thread had taken it up already
        assert f["done"].sum() in (18, 24) and finished[:3] == [6, 6, 6]
    again = classify_batch(config, params, scen, n_steps, model, cache, "d", threads=2)
    for key in ("cls", "argument", "d_bd_min", "m_tet_min"):
        np.testing.assert_array_equal(again[key], runs[1][key], err_msg=key)


def test_in_threads_order_errors_and_the_calling_thread():
    caller, seen = threading.get_ident(), []

    def work(x):
        if x == 3:
            raise RuntimeError("boom")
        return x * x, threading.get_ident()

    def finished(x, out, at_once):
        assert threading.get_ident() == caller  # files are written by the caller only
        seen.append((x, out[0], at_once))

    in_threads(work, [0, 1, 2], 2, finished)
    assert seen[0] == (0, 0, 1)  # the first alone (its compilations)
    assert sorted(seen[1:]) == [(1, 1, 2), (2, 4, 2)]
    with pytest.raises(RuntimeError, match="boom"):
        in_threads(work, [0, 1, 2, 3, 4], 2, lambda *a: None)


def test_reconcile():
    cls = np.array([UNDECIDED, UNAVOIDABLE, AVOIDABLE, UNDECIDED])
    safe = np.array([True, True, False, False])
    final, upgraded, contradictions = reconcile(cls, safe)
    assert list(final) == [AVOIDABLE, UNAVOIDABLE, AVOIDABLE, UNDECIDED]
    assert (upgraded, contradictions) == (1, 1)


def test_resampling_is_deterministic_per_key(tmp_path, monkeypatch):
    path = tmp_path / "s.toml"
    path.write_text(
        SWEEP.replace("[generator]", "[generator]\nexclude_unavoidable = true")
    )
    sweep = load_sweep(path)
    assert sweep.exclude_unavoidable
    flagged = {(2, 0), (4, 0), (4, 1)}  # (index, attempt) "proven unavoidable"
    state = {"attempts": np.zeros(6, int)}

    def fake(sw, scen, rows, indices):
        return np.array([(int(r), int(state["attempts"][r])) in flagged for r in rows])

    monkeypatch.setattr(sweep_avoid, "_proven_unavoidable", fake)
    gen = encounters.generate_batch

    def gen_tracking(*a, attempts=None, **k):
        if attempts is not None:
            idx = np.asarray(a[2])
            state["attempts"][idx] = attempts
        return gen(*a, attempts=attempts, **k)

    monkeypatch.setattr(encounters, "generate_batch", gen_tracking)
    scen, info, attempts = sweep_avoid.generate_avoidable(sweep, np.arange(6))
    assert list(attempts) == [0, 0, 1, 0, 2, 0]
    base, _ = gen(
        sweep.generator, sweep.seed, np.arange(6), sweep.duration, sweep.dt, sweep.dtype
    )
    again, _ = gen(
        sweep.generator,
        sweep.seed,
        np.arange(6),
        sweep.duration,
        sweep.dt,
        sweep.dtype,
        attempts=attempts,
    )
    for a, b, c in zip(
        jax.tree.leaves(scen),
        jax.tree.leaves(again),
        jax.tree.leaves(base),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)  # reproducible from (key, attempt)
        np.testing.assert_array_equal(a[[0, 1, 3, 5]], c[[0, 1, 3, 5]])
    assert not np.array_equal(scen.obstacles.position[4], base.obstacles.position[4])
