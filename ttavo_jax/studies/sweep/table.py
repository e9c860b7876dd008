"""A sweep's results as a table: one row per (point, scenario) run (``results.csv``).

Columns (docs/files.md): ``point``, ``label``, the point's settings
(:data:`~ttavo_jax.config.grid.SETTING_KEYS`), the generated scenario's parameters,
the run metrics (:data:`METRIC_COLUMNS`), d_bd,min per vessel slot, the critical
vessel and the failure mode, the traced parameters (prefixed ``param_``), and then any
extra per-encounter columns another study adds (:func:`results_columns`'s ``extra``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ttavo_jax.config.grid import SETTING_KEYS, format_value
from ttavo_jax.config.sweep import Sweep
from ttavo_jax.core.types import PARAM_KEYS, RH_PARAM_KEYS
from ttavo_jax.io.results import format_cell
from ttavo_jax.planners.registry import BUILTIN
from ttavo_jax.planners.registry import load as load_planner
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
from ttavo_jax.studies.sweep.result import SweepResult
from ttavo_jax.studies.sweep.statistics import ReportInputs

# Traced parameter columns are prefixed: ``tether_length_max`` is both a parameter
# (L_max) and a metric (the largest L reached).
PARAM_COLUMN_PREFIX = "param_"

METRIC_COLUMNS = (
    "safe",
    "d_bd_min",
    "m_tet_min",
    "tether_length_max",
    "release_time",
    "emergency_steps",
    "hull_clearance_min",
    "tracking_error_mean",
    "tracking_error_max",
)
_VESSEL_FIELDS = (
    "length",
    "beam",
    "draft",
    "speed",
    "heading_deg",
    "course_rel_deg",
    "miss_distance",
    "cpa_time",
)


def failure_mode(d_bd_min: np.ndarray, m_tet_min: np.ndarray) -> np.ndarray:
    """'' (safe) | 'domain' (d_bd,min ≤ 0) | 'tether' (m_tet,min ≤ 0) | 'both'."""
    dom = ~(d_bd_min > 0)
    tet = ~(m_tet_min > 0)
    return np.where(
        dom & tet, "both", np.where(dom, "domain", np.where(tet, "tether", ""))
    )


def critical_vessel(metrics: Mapping[str, np.ndarray], n_slots: int) -> np.ndarray:
    """(P, S) int, 1-based slot of the vessel with the smallest d_bd,min."""
    per = np.stack([metrics[f"d_bd_min_{i + 1}"] for i in range(n_slots)], -1)
    return np.argmin(per, axis=-1) + 1


def scenario_table(sweep: Sweep, info: Any) -> dict[str, np.ndarray]:
    """Per-scenario generated parameters (S rows), keyed by CSV column name."""
    vt = np.asarray(info.vessel_type)
    cols: dict[str, np.ndarray] = {
        "scenario": np.arange(sweep.scenarios),
        "encounter": np.asarray([ENCOUNTER_TYPES[t] for t in vt[:, 0]]),
        "n_vessels": np.asarray(info.n_vessels),
        "route_turns": np.asarray(info.route_turns),
        "hrov_depth": np.asarray(info.hrov_depth),
        "hrov_speed": np.asarray(info.hrov_speed),
        "current_x": np.asarray(info.current)[:, 0],
        "current_y": np.asarray(info.current)[:, 1],
        "noise_position_std": np.asarray(info.noise_std)[:, 0],
        "noise_velocity_std": np.asarray(info.noise_std)[:, 1],
        "noise_seed": np.asarray(info.noise_seed),
    }
    for i in range(sweep.generator.slots):
        j = i + 1
        cols[f"type_{j}"] = np.asarray(
            [ENCOUNTER_TYPES[t] if t >= 0 else "" for t in vt[:, i]]
        )
        for field in _VESSEL_FIELDS:
            cols[f"{field}_{j}"] = np.asarray(getattr(info, field))[:, i]
    return cols


def _extra_cells(
    extra: Mapping[str, np.ndarray], n_points: int, n_scen: int, digits: int
) -> dict[str, list[list[str]]]:
    """Each extra column as (P, S) text; an (S,) column repeats for every point."""
    out = {}
    for name, values in extra.items():
        a = np.asarray(values)
        if a.shape == (n_scen,):
            a = np.broadcast_to(a, (n_points, n_scen))
        if a.shape != (n_points, n_scen):
            raise ValueError(
                f"extra column {name!r}: shape {a.shape}, expected ({n_scen},) or "
                f"({n_points}, {n_scen})"
            )
        out[name] = [[format_cell(v, digits) for v in row] for row in a]
    return out


def results_columns(
    result: SweepResult, extra: Mapping[str, np.ndarray] | None = None
) -> tuple[list[str], list[list[str]]]:
    """CSV header and rows (point-major: every scenario of point 0, then point 1…).

    Args:
        result: the sweep's metrics and generated scenarios.
        extra: more per-encounter columns, appended in order: name → (S,) values
            (the same for every point) or (P, S) values.
    """
    sweep, m = result.sweep, result.metrics
    digits = 17 if sweep.dtype == "float64" else 9
    scen_cols = scenario_table(sweep, result.info)
    n_slots = sweep.generator.slots
    critical = critical_vessel(m, n_slots)
    vt = np.asarray(result.info.vessel_type)
    failure = failure_mode(m["d_bd_min"], m["m_tet_min"])
    extra_text = _extra_cells(extra or {}, len(sweep.points), sweep.scenarios, digits)
    param_keys = csv_param_keys(sweep)
    own_keys = planner_param_keys(sweep)
    checks = _extra_cells(
        checks_columns(sweep, m), len(sweep.points), sweep.scenarios, digits
    )
    header = (
        ["point", "label", *SETTING_KEYS]
        + list(scen_cols)
        + list(METRIC_COLUMNS)
        + [f"d_bd_min_{i + 1}" for i in range(n_slots)]
        + ["critical_vessel", "critical_type", "failure"]
        + list(checks)
        + [PARAM_COLUMN_PREFIX + k for k in param_keys]
        + [PARAM_COLUMN_PREFIX + k for k in own_keys]
        + list(extra_text)
    )
    scen_text = [[format_cell(v, digits) for v in col] for col in scen_cols.values()]
    rows: list[list[str]] = []
    for j, point in enumerate(sweep.points):
        setting = point.setting
        head = [str(j), point.label] + [_setting_text(setting[k]) for k in SETTING_KEYS]
        tail = [repr(v) for k, v in point.traced if k in param_keys]
        own = dict(point.planner_params)
        tail += [repr(own[k]) if k in own else "" for k in own_keys]
        for s in range(sweep.scenarios):
            n_active = int(result.info.n_vessels[s])
            per = [
                format_cell(m[f"d_bd_min_{i + 1}"][j, s], digits)
                if i < n_active
                else ""
                for i in range(n_slots)
            ]
            cv = int(critical[j, s])
            rows.append(
                head
                + [col[s] for col in scen_text]
                + [format_cell(m[k][j, s], digits) for k in METRIC_COLUMNS]
                + per
                + [str(cv), ENCOUNTER_TYPES[vt[s, cv - 1]], str(failure[j, s])]
                + [cells[j][s] for cells in checks.values()]
                + tail
                + [cells[j][s] for cells in extra_text.values()]
            )
    return header, rows


def csv_param_keys(sweep: Any) -> list[str]:
    """The traced keys with a ``param_`` column: all, except the rh-search keys
    (:data:`RH_PARAM_KEYS`) when no point's planner reads them (docs/files.md)."""
    reads = {k for p in sweep.points for k in load_planner(p.setting["planner"]).reads}
    rh = bool(reads & set(RH_PARAM_KEYS))
    return [k for k in PARAM_KEYS if rh or k not in RH_PARAM_KEYS]


def planner_param_keys(sweep: Any) -> list[str]:
    """The plug-in planners' own parameters that some point sets (sorted)."""
    return sorted({k for p in sweep.points for k, _ in p.planner_params})


def checks_columns(sweep: Any, m: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``planner_error`` (first step with a non-finite command, '' if none) and
    ``limit_violations`` (steps whose command was clipped), as (P, S) columns, when a
    point's planner is a plug-in or some run has either (docs/planners.md); else {}."""
    errors = np.asarray(m.get("planner_error_step", -1))
    limits = np.asarray(m.get("limit_violations", 0))
    plug_in = any(p.setting["planner"] not in BUILTIN for p in sweep.points)
    if not (plug_in or np.any(errors >= 0) or np.any(limits > 0)):
        return {}
    shape = (len(sweep.points), sweep.scenarios)
    errors = np.broadcast_to(errors, shape)
    text = np.where(errors >= 0, errors.astype(str), "")
    return {
        "planner_error": text,
        "limit_violations": np.broadcast_to(limits, shape).astype(int),
    }


def _setting_text(value: Any) -> str:
    return format_value(value) if isinstance(value, bool) else str(value)


def report_inputs(
    result: SweepResult,
    extra: Mapping[str, np.ndarray] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> ReportInputs:
    """The statistics' and report's view of a sweep result (arrays (P, S))."""
    sweep, m = result.sweep, result.metrics
    vt = np.asarray(result.info.vessel_type)
    critical = critical_vessel(m, sweep.generator.slots)
    return ReportInputs(
        name=sweep.name,
        n_scenarios=sweep.scenarios,
        duration=sweep.duration,
        dt=sweep.dt,
        labels=[p.label for p in sweep.points],
        settings=[p.setting | p.values for p in sweep.points],
        swept=list(sweep.swept),
        safe=np.asarray(m["safe"], bool),
        d_bd_min=np.asarray(m["d_bd_min"], float),
        m_tet_min=np.asarray(m["m_tet_min"], float),
        emergency_steps=np.asarray(m["emergency_steps"], int),
        release_time=np.asarray(m["release_time"], float),
        tracking_error_mean=np.asarray(m["tracking_error_mean"], float),
        hull_clearance_min=np.asarray(m["hull_clearance_min"], float),
        encounter=[ENCOUNTER_TYPES[t] for t in vt[:, 0]],
        critical_type=np.asarray(
            [
                [ENCOUNTER_TYPES[vt[s, c - 1]] for s, c in enumerate(row)]
                for row in critical
            ]
        ),
        n_vessels=np.asarray(result.info.n_vessels),
        source=sweep.source,
        extra={k: np.asarray(v) for k, v in (extra or {}).items()},
        provenance=dict(provenance) if provenance else None,
        checks={
            "planner_error": np.asarray(m.get("planner_error_step", -1)),
            "limit_violations": np.asarray(m.get("limit_violations", 0)),
        },
    )
