"""Results of a sweep over a fixed encounter set (``[sweep] situations``).

:func:`situation_table` is the Markdown table of such a sweep: one row per
situation, one column per parameter point (safe / unsafe and d_bd,min), plus the
avoidability class when the sweep has one. :func:`small_multiples` draws every
situation's trajectories in one figure, one panel per situation, the USV path of
each point in its colour; :func:`set_trajectories` re-runs the situations one by
one (:func:`ttavo_jax.studies.run.simulate_spec`, the same runs as the sweep's) to
record them.

``python -m ttavo_jax.studies.sweep.set_figures SWEEP.toml DIR OUT.png`` writes the
figure of the sweep whose results are in DIR and prints the table
(docs/results/imazu.md).
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ttavo_jax.studies.run.simulate import simulate_spec

POINT_COLORS = ("tab:blue", "tab:orange", "tab:red", "tab:green", "tab:purple")
SHIP_COLOR = "0.45"


def situation_table(sweep: Any, results_csv: str | Path) -> str:
    """Markdown table: situation × point, ``safe``/``unsafe`` and d_bd,min (m).

    Args:
        sweep: the :class:`~ttavo_jax.config.sweep.Sweep` (with ``situations``).
        results_csv: its ``results.csv``.
    """
    with open(results_csv, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    cell: dict[tuple[int, int], str] = {}
    avoid: dict[int, str] = {}
    for r in rows:
        s, p = int(r["scenario"]), int(r["point"])
        word = "safe" if r["safe"] in ("1", "True", "true") else "unsafe"
        cell[s, p] = f"{word} {float(r['d_bd_min']):.2f}"
        if r.get("avoidability"):
            avoid[s] = r["avoidability"]
    labels = [p.label for p in sweep.points]
    head = ["situation", "targets", *labels] + (["avoidability"] if avoid else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s, (name, spec) in enumerate(sweep.situations):
        ships = ", ".join(_short(r) for r in _types(spec))
        row = [name, ships] + [cell.get((s, p), "–") for p in range(len(labels))]
        row += [avoid.get(s, "")] if avoid else []
        lines.append("| " + " | ".join(row) + " |")
    n_sit = len(sweep.situations)
    safe = [
        sum(cell.get((s, p), "").startswith("safe ") for s in range(n_sit))
        for p in range(len(labels))
    ]
    total = ["**safe**", ""] + [f"**{n}/{n_sit}**" for n in safe]
    lines.append("| " + " | ".join(total + ([""] if avoid else [])) + " |")
    return "\n".join(lines) + "\n"


def _types(spec: Any) -> list[int]:
    from ttavo_jax.studies.sweep.sets import vessel_geometry

    return [int(vessel_geometry(spec, o)[0]) for o in spec.obstacles]


def _short(code: int) -> str:
    return ("HO", "CR-S", "CR-P", "OT", "OTd")[code]


def set_trajectories(sweep: Any) -> list[dict[str, Any]]:
    """Per situation, per point label, the recorded trajectory and metrics.

    Returns:
        One dict per situation: ``{label: (Trajectory, summary)}`` (host arrays,
        :func:`ttavo_jax.studies.run.simulate.metrics_summary`).
    """
    out = []
    for _, spec in sweep.situations:
        runs = {}
        for p in sweep.points:
            run_spec = spec.replace(
                duration=sweep.duration, dt=sweep.dt, planner=p.setting["planner"],
                model=p.model, params=p.file_params(),
            )  # fmt: skip
            _, traj, summary = simulate_spec(run_spec, True, sweep.dtype == "float64")
            runs[p.label] = (traj, summary)
        out.append(runs)
    return out


def small_multiples(
    names: Sequence[str],
    runs: Sequence[Mapping[str, tuple[Any, Mapping[str, Any]]]],
    ncols: int = 6,
) -> Figure:
    """One panel per situation: HROV route (dashed), target ships (dotted, a dot at
    the start), the USV path of each point (a cross at its end where the run is
    unsafe); the title marks each point safe ✓ or unsafe ✗ in legend order.

    Args:
        names: panel titles.
        runs: per panel, ``{label: (Trajectory, metrics summary)}`` as
            :func:`set_trajectories` returns them.
        ncols: panels per row.
    """
    nrows = math.ceil(len(names) / ncols)
    fig = Figure(figsize=(2.6 * ncols, 2.3 * nrows + 0.6), layout="constrained")
    axes = np.atleast_2d(fig.subplots(nrows, ncols, squeeze=False))
    labels = list(runs[0]) if runs else []
    for k, ax in enumerate(axes.flat):
        if k >= len(names):
            ax.set_axis_off()
            continue
        _panel(ax, names[k], runs[k], labels)
    handles = [
        axes.flat[0].plot([], [], color=POINT_COLORS[j % 5], lw=1.2)[0]
        for j in range(len(labels))
    ]
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels),
               fontsize=8)  # fmt: skip
    return fig


def _panel(ax, name: str, runs: Mapping[str, Any], labels: Sequence[str]) -> None:
    first, summary0 = next(iter(runs.values()))
    p_obs = np.asarray(first.p_obs)
    n = len(summary0["d_bd_min_per_obstacle"])  # the real (unpadded) vessels
    p_hrov = np.asarray(first.p_hrov)
    ax.plot(p_hrov[:, 0], p_hrov[:, 1], "--", color="0.2", lw=0.8)
    for i in range(n):
        ax.plot(p_obs[:, i, 0], p_obs[:, i, 1], ":", color=SHIP_COLOR, lw=0.8)
        ax.plot(p_obs[0, i, 0], p_obs[0, i, 1], "o", color=SHIP_COLOR, ms=2)
    safe = []
    for j, label in enumerate(labels):
        traj, summary = runs[label]
        p = np.asarray(traj.p_usv)
        color = POINT_COLORS[j % 5]
        ax.plot(p[:, 0], p[:, 1], color=color, lw=1.0)
        if not summary["safe"]:
            ax.plot(p[-1, 0], p[-1, 1], "x", color=color, ms=4)
        safe.append("✓" if summary["safe"] else "✗")
    ax.set_title(f"{name}  {' '.join(safe)}", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ttavo_jax.studies.sweep.set_figures SWEEP.toml DIR OUT.png``."""
    from ttavo_jax.config.sweep import load_sweep
    from ttavo_jax.studies.run.simulate import figure_bytes

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep")
    ap.add_argument("results", help="the sweep's output directory")
    ap.add_argument("figure", help="output PNG")
    args = ap.parse_args(argv)
    sweep = load_sweep(args.sweep)
    print(situation_table(sweep, Path(args.results) / "results.csv"), end="")
    runs = set_trajectories(sweep)
    fig = small_multiples([n for n, _ in sweep.situations], runs)
    Path(args.figure).write_bytes(figure_bytes(fig, "png", dpi=110))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
