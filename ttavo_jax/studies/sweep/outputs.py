"""A finished sweep's files: results.csv, results.npz, summary.json, report.md with
its figures, and timing.json (docs/files.md); each records
:func:`ttavo_jax.runtime.provenance`."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.io.results import csv_text, json_text, npz_bytes, write_json
from ttavo_jax.runtime import provenance
from ttavo_jax.studies.sweep import report, statistics
from ttavo_jax.studies.sweep.result import SweepResult
from ttavo_jax.studies.sweep.table import report_inputs, results_columns, scenario_table


def results_arrays(result: SweepResult, extra: Mapping[str, np.ndarray]) -> dict:
    """``results.npz``: metrics, scenario table, obstacle tracks, routes, points."""
    sweep = result.sweep
    arrays: dict[str, np.ndarray] = {
        f"metric_{k}": v for k, v in sorted(result.metrics.items())
    }
    for k, v in scenario_table(sweep, result.info).items():
        arrays[f"scenario_{k}"] = np.asarray(v)
    obs = result.scenarios.obstacles
    arrays["obs_position"] = np.asarray(obs.position)
    arrays["obs_velocity"] = np.asarray(obs.velocity)
    arrays["route"] = np.asarray(result.scenarios.route)
    arrays["route_count"] = np.asarray(result.scenarios.route_count)
    arrays["points"] = np.asarray(
        json.dumps([{"label": p.label, **p.setting, **p.values} for p in sweep.points])
    )
    arrays["sweep"] = np.asarray(json.dumps(sweep.canonical(), sort_keys=True))
    arrays.update({f"extra_{k}": np.asarray(v) for k, v in extra.items()})
    return arrays


def summary_record(result: SweepResult, inputs: statistics.ReportInputs) -> dict:
    """``summary.json``: per point the safe rate with its 95 % Wilson CI, the failure
    counts and the margins' medians; the sweep's identity and provenance."""
    sweep = result.sweep
    return {
        "name": sweep.name,
        "source": sweep.source,
        "config_hash": sweep.config_hash,
        "scenarios": sweep.scenarios,
        "n_steps": sweep.n_steps,
        "dt": sweep.dt,
        "dtype": sweep.dtype,
        "points": statistics.summary(inputs),
        "provenance": result.timing.get("provenance") or provenance(),
    }


def write_results(
    result: SweepResult,
    out: str | os.PathLike,
    extra: Mapping[str, np.ndarray] | None = None,
    sections: Sequence[report.Section] = report.SECTIONS,
    figures: Sequence[report.FigureMaker] = report.FIGURES,
    summary_extra: Mapping[str, object] | None = None,
) -> None:
    """results.csv, results.npz, summary.json, report.md + figures, timing.json.

    Args:
        result: the finished sweep.
        out: its folder.
        extra: more per-encounter columns (name → (S,) or (P, S) values), appended
            to results.csv and results.npz (``extra_<name>``) and passed to the
            report sections (``ReportInputs.extra``).
        sections, figures: the report's sections and figure makers
            (:mod:`ttavo_jax.studies.sweep.report`).
        summary_extra: more top-level entries of summary.json (another study's
            summary, e.g. ``avoidability``).
    """
    out = Path(out)
    extra = dict(extra or {})
    atomic_write(out / "results.csv", csv_text(*results_columns(result, extra)))
    atomic_write(out / "results.npz", npz_bytes(results_arrays(result, extra)))
    prov = result.timing.get("provenance")
    inputs = report_inputs(result, extra, prov)
    write_json(
        out / "summary.json", summary_record(result, inputs) | dict(summary_extra or {})
    )
    report.write_report(out, inputs, sections, figures)
    # timing.json keeps one record per session (a resumed sweep appends one).
    sessions = []
    try:
        sessions = json.loads((out / "timing.json").read_text())["sessions"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    atomic_write(
        out / "timing.json", json_text({"sessions": [*sessions, result.timing]})
    )
