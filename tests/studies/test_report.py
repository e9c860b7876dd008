"""Sweep statistics and the report: hand-checked intervals and tests, prose generated
from the numbers, sections that other studies extend, the provenance footer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
from ttavo_jax.studies.sweep import report, statistics
from ttavo_jax.studies.sweep.statistics import ReportInputs


def test_wilson_interval_hand_values():
    # 8/10 at z = 1.96: centre (0.8 + 0.19208)/1.38416, half 1.96/1.38416·√(0.016 +
    # 0.009604) — computed by hand: [0.4902, 0.9433].
    lo, hi = statistics.wilson_interval(8, 10, 1.96)
    assert lo == pytest.approx(0.490161, abs=1e-5)
    assert hi == pytest.approx(0.943318, abs=1e-5)
    lo, hi = statistics.wilson_interval(0, 10, 1.96)  # [0, z²/(n + z²)]
    assert lo == 0.0 and hi == pytest.approx(1.96**2 / (10 + 1.96**2), abs=1e-9)
    lo, hi = statistics.wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(
        1 - 1.959963984540054**2 / (10 + 3.8415), 1e-3
    )
    assert all(math.isnan(x) for x in statistics.wilson_interval(0, 0))


def test_mcnemar_exact():
    assert statistics.mcnemar_exact(0, 0) == 1.0
    assert statistics.mcnemar_exact(5, 0) == pytest.approx(2 / 32)
    assert statistics.mcnemar_exact(3, 3) == 1.0
    assert statistics.mcnemar_exact(1, 9) == statistics.mcnemar_exact(9, 1)
    assert statistics.mcnemar_exact(1, 9) == pytest.approx(2 * 11 / 1024)


def synthetic_inputs(**kw) -> ReportInputs:
    """Reference fails 4 runs (2 domain, 2 tether); 'fix' repairs the tether ones."""
    n = 10
    base = {**statistics.PAPER_SETTINGS}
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
    return ReportInputs(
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
        **kw,
    )


def test_report_prose_is_generated_from_the_numbers(tmp_path):
    inputs = synthetic_inputs()
    assert statistics.reference_point(inputs) == 0
    stats = statistics.point_stats(inputs)
    assert (stats[0].safe, stats[0].domain_failures, stats[0].tether_failures) == (
        6,
        2,
        2,
    )
    pr = statistics.paired(inputs, 0, 1)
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
    assert "Written by ttavo_jax" not in text  # no provenance given: no footer


def test_provenance_footer():
    prov = {"ttavo_jax": "0.1.0", "git_commit": "abc123", "python": "3.11.7",
            "jax": "0.10.2", "numpy": "2.0", "device": "cpu:cpu", "device_count": 1,
            "determinism": "avx", "xla_flags": "--xla_cpu_max_isa=AVX"}  # fmt: skip
    text = report.report_text(synthetic_inputs(provenance=prov), _files())
    footer = text[text.index("\n---\n") :]
    for value in ("0.1.0", "abc123", "3.11.7", "0.10.2", "NumPy 2.0", "cpu:cpu",
                  "--xla_cpu_max_isa=AVX"):  # fmt: skip
        assert value in footer
    assert text.rstrip().endswith("the configuration: sweep.json.*")


def _files() -> dict[str, str]:
    keys = ("safe_rate", "failures", "d_bd_min", "m_tet_min", "encounters")
    return {k: f"{k}.png" for k in keys}


def test_sections_are_a_list_other_studies_extend():
    inputs = synthetic_inputs(extra={"avoidability": np.array([1.0] * 10)})

    def avoid_section(c: report.Context) -> list[str]:
        share = float(np.mean(c.inputs.extra["avoidability"]))
        return ["## Avoidability", "", f"{share:.0%} avoidable; ref {c.r.label}", ""]

    sections = [*report.SECTIONS[:-1], avoid_section, report.SECTIONS[-1]]
    text = report.report_text(inputs, _files(), sections)
    assert "## Avoidability\n\n100% avoidable; ref tta-vo\n" in text
    assert text.index("## Per encounter type") < text.index("## Avoidability")
    assert report.report_text(inputs, _files()).count("## ") == 5
    # Only the intro: a report of one section.
    only = report.report_text(inputs, _files(), [report.intro_section])
    assert only.startswith("# Sweep report: synthetic") and "## How safe" not in only


def test_summary_per_point():
    rows = statistics.summary(synthetic_inputs())
    assert [r["label"] for r in rows] == ["tta-vo", "tta-vo+soft-tether", "basic-vo"]
    r = rows[0]
    assert (r["runs"], r["safe"], r["safe_rate"]) == (10, 6, 0.6)
    assert r["safe_rate_ci95"] == pytest.approx(list(statistics.wilson_interval(6, 10)))
    assert r["failures"] == {"unsafe": 4, "domain": 2, "domain_marginal": 0,
                             "tether": 2, "both": 0, "hull_contact": 0}  # fmt: skip
    assert r["median"] == {"d_bd_min": 1.0, "m_tet_min": 1.0}
    assert rows[2]["median"]["d_bd_min"] == -2.0
    assert rows[1]["settings"]["tether_constraint"] == "soft"
