"""The paper's experiment (docs/method.md §4): the ablation runs, figures and table.

The built-in paper scenario is run with basic-vo, planar-vo and tta-vo in the paper's
configuration, and with tta-vo plus every extension of docs/method.md §3
(:data:`PAPER_EXTENSIONS`). :func:`run_paper` writes into one folder the four
trajectory files, the figures of :func:`paper_figures`, ``summary.json`` (metrics,
parameters and :func:`~ttavo_jax.runtime.provenance`) and ``table.md``
(:func:`format_paper_table`, our runs beside the paper's Gazebo figures).
``ttavo paper`` and notebook 01 call these functions.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.studies.run.simulate import (
    dtype_name,
    figure_bytes,
    fmt,
    reported_as,
    run_arrays,
    simulate_spec,
    write_file,
)

# tta-vo with every docs/method.md §3 extension on (the fourth run).
PAPER_EXTENSIONS: dict[str, Any] = {
    "risk_screening": "domain",
    "emergency": "max-clearance",
    "tether_constraint": "soft",
    "recovery_guard": True,
    "weight_speed": 0.5,
}
# The paper's Gazebo figures (§IV, docs/method.md §4).
PAPER_FIGURES: dict[str, dict[str, Any]] = {
    "tta-vo": {
        "d_bd_min_per_obstacle": [2.2, 3.4, 1.9],
        "d_bd_min": 1.9,
        "m_tet_min": 2.55,
        "tether_length_max": 25.0,
    },
    "planar-vo": {"d_bd_min": 3.48, "m_tet_min": -3.27},
    "basic-vo": {"d_bd_min": -2.73},
}
RUN_NAMES = ("basic-vo", "planar-vo", "tta-vo", "tta-vo+ext")


def paper_runs(
    planners: tuple[str, ...] = (), model: str | None = None
) -> dict[str, Any]:
    """The four runs of the paper experiment, then one per extra planner reference
    (``ttavo paper --planner P``): name → ScenarioSpec.

    ``model``: the USV model of every run (None: the paper scenario's, kinematic).
    """
    from ttavo_jax.config.scenario import paper_scenario

    runs = {
        "basic-vo": paper_scenario("basic-vo"),
        "planar-vo": paper_scenario("planar-vo"),
        "tta-vo": paper_scenario("tta-vo"),
        "tta-vo+ext": paper_scenario("tta-vo").replace(params=dict(PAPER_EXTENSIONS)),
    }
    for reference in planners:
        runs.setdefault(reference, paper_scenario(reference))
    if model is not None:
        runs = {name: spec.replace(model=model) for name, spec in runs.items()}
    return runs


def file_stem(name: str) -> str:
    """A run name as a file-name part: ``tta-vo_ext`` for ``tta-vo+ext``, and any
    character of a planner reference other than letters, digits, ``-`` and ``.``
    replaced by ``_``."""
    return "".join(c if c.isalnum() or c in "-." else "_" for c in name)


def trajectory_file(name: str) -> str:
    """File name of a run's trajectory: ``traj_tta-vo_ext.npz`` for ``tta-vo+ext``."""
    return f"traj_{file_stem(name)}.npz"


def format_paper_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown table: our runs (name → :func:`metrics_summary`) beside the paper's."""
    head = (
        "| run | d_bd,min v1 [m] | v2 [m] | v3 [m] | d_bd,min all [m] | m_tet,min [m] "
        "| L_max [m] | release [s] | emergency steps | hull min [m] | safe |"
    )
    rule = "|" + "---|" * 11
    lines = [head, rule]

    def row(name: str, r: Mapping[str, Any]) -> str:
        per = list(r.get("d_bd_min_per_obstacle", [])) + [None] * 3
        cells = [
            name,
            *(fmt(v) for v in per[:3]),
            fmt(r.get("d_bd_min")),
            fmt(r.get("m_tet_min")),
            fmt(r.get("tether_length_max"), 1),
            fmt(r.get("release_time"), 1),
            fmt(r.get("emergency_steps")),
            fmt(r.get("hull_clearance_min")),
            fmt(r.get("safe")),
        ]
        return "| " + " | ".join(cells) + " |"

    for name in ("basic-vo", "planar-vo", "tta-vo"):
        lines.append(row(f"paper {name} (Gazebo)", PAPER_FIGURES[name]))
        lines.append(row(f"ours {name}", results[name]))
    if "tta-vo+ext" in results:
        lines.append(row("ours tta-vo + all §3 extensions", results["tta-vo+ext"]))
    for name in results:
        if name not in RUN_NAMES:  # ttavo paper --planner P
            lines.append(row(f"`{name}`", results[name]))
    return "\n".join(lines)


def paper_figures(trajectories: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The paper figures of the four runs: file name → matplotlib Figure.

    Args:
        trajectories: run name (:data:`RUN_NAMES`) → trajectory arrays.
    """
    from ttavo_jax.studies.figures import run as fr

    traj = trajectories
    paper_d_bd = PAPER_FIGURES["tta-vo"]["d_bd_min_per_obstacle"]
    ext_title = "tta-vo + all docs/method.md §3 extensions"
    extra = {
        f"fig5b_trajectories_{file_stem(name)}.png": fr.trajectory_figure(
            traj[name], title=f"{name}, every 10 s"
        )
        for name in traj
        if name not in RUN_NAMES
    }
    return extra | {
        "fig5b_trajectories_tta-vo.png": fr.trajectory_figure(
            traj["tta-vo"], title="tta-vo (paper configuration), every 10 s"
        ),
        "fig5b_trajectories_tta-vo_ext.png": fr.trajectory_figure(
            traj["tta-vo+ext"], title=ext_title
        ),
        "fig5b_trajectories_planar-vo.png": fr.trajectory_figure(
            traj["planar-vo"], title="planar-vo, every 10 s"
        ),
        "fig5b_trajectories_basic-vo.png": fr.trajectory_figure(
            traj["basic-vo"], title="basic-vo, every 10 s"
        ),
        "fig6a_tether_length.png": fr.tether_length_figure(
            {k: traj[k] for k in ("tta-vo", "tta-vo+ext", "planar-vo")}
        ),
        "fig6b_boundary_distance.png": fr.boundary_distance_figure(
            traj["tta-vo"],
            title="d_bd per vessel, tta-vo (paper configuration)",
            reference=paper_d_bd,
        ),
        "fig6b_boundary_distance_ext.png": fr.boundary_distance_figure(
            traj["tta-vo+ext"],
            title=f"d_bd per vessel, {ext_title}",
            reference=paper_d_bd,
        ),
        "fig7_ablation.png": fr.ablation_figure(
            traj["basic-vo"],
            traj["planar-vo"],
            traj["tta-vo"],
            paper={
                "basic-vo": -2.73,
                "planar-vo": 3.48,
                "planar-vo m_tet": -3.27,
                "tta-vo m_tet": 2.55,
            },
        ),
        "failure_mechanisms.png": fr.failure_figure(
            traj["tta-vo"], title="failure mechanisms, tta-vo (paper configuration)"
        ),
        "failure_mechanisms_ext.png": fr.failure_figure(
            traj["tta-vo+ext"], title=ext_title
        ),
    }


def prepare_output_dir(out_dir: str | os.PathLike, key: str = "--out") -> Path:
    """Create ``out_dir`` if needed; ConfigError (``key``) if it cannot be written."""
    path = Path(out_dir)
    if path.exists() and not path.is_dir():
        raise ConfigError(str(path), key, "exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(str(path), key, err.strerror or str(err)) from None
    if not os.access(path, os.W_OK):
        raise ConfigError(str(path), key, "directory is not writable")
    return path


def simulate_runs(
    runs: Mapping[str, Any],
    out_dir: Path,
    x64: bool = False,
    log: Callable[[str], None] | None = None,
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """Simulate each run, write its trajectory file into ``out_dir``.

    Returns:
        ``(trajectories, results)``: name → trajectory arrays, and name →
        :func:`~ttavo_jax.studies.run.simulate.metrics_summary` plus ``mechanisms``
        (step category counts) and ``wall_s``.
    """
    from ttavo_jax.io.trajectory import save_trajectory
    from ttavo_jax.studies.figures.run import category_counts

    trajectories: dict[str, dict[str, Any]] = {}
    results: dict[str, dict[str, Any]] = {}
    for name, spec in runs.items():
        start = time.perf_counter()
        sim, traj, summary = simulate_spec(spec, x64=x64)
        arrays = run_arrays(traj, sim, spec, summary, x64=x64)
        path = out_dir / trajectory_file(name)
        with reported_as(path):
            save_trajectory(path, arrays)
        summary["mechanisms"] = category_counts(arrays)
        summary["wall_s"] = round(time.perf_counter() - start, 2)
        trajectories[name], results[name] = arrays, summary
        if log is not None:
            log(f"{name:<12} done in {summary['wall_s']:.1f} s -> {path}")
    return trajectories, results


def run_paper(
    out_dir: str | os.PathLike,
    x64: bool = False,
    log: Callable[[str], None] | None = None,
    planners: tuple[str, ...] = (),
    model: str | None = None,
) -> dict[str, Any]:
    """Run the paper experiment and write everything into ``out_dir``.

    Args:
        out_dir: output folder (created; ConfigError if it cannot be written).
        x64: compute in float64.
        model: USV model of every run (None: kinematic, the paper scenario's).
        log: called with one progress line per finished run.
        planners: more planner references, each run on the paper scenario beside
            the four runs (a table row and a trajectory figure each).

    Returns:
        The ``summary.json`` contents, plus ``table`` (the ``table.md`` text).
    """
    from ttavo_jax.config.scenario_text import dumps_scenario
    from ttavo_jax.io.trajectory import params_record
    from ttavo_jax.runtime import provenance

    out = prepare_output_dir(out_dir)
    runs = paper_runs(tuple(planners), model)
    trajectories, results = simulate_runs(runs, out, x64=x64, log=log)
    figures = paper_figures(trajectories)
    for filename, fig in figures.items():
        write_file(out / filename, figure_bytes(fig))
    summary = {
        "scenario": dumps_scenario(runs["tta-vo"]),
        "extensions": PAPER_EXTENSIONS,
        "paper": PAPER_FIGURES,
        "runs": {
            name: {**results[name], "params": params_record(runs[name])}
            for name in runs
        },
        "figures": sorted(figures),
        "dtype": dtype_name(x64),
        "provenance": provenance(),
    }
    table = format_paper_table(results)
    write_file(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    write_file(out / "table.md", table + "\n")
    return {**summary, "table": table}
