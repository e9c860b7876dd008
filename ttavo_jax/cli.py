"""The ``ttavo`` command line.

* ``ttavo simulate SCENARIO.toml`` — one closed-loop run, writes the SPEC §7 trajectory
  file and prints the SPEC §6 metrics.
* ``ttavo paper`` — the paper's scenario with the three ablation variants and tta-vo
  with every SPEC §3 extension; writes the figures, ``summary.json`` and a table beside
  the paper's numbers.
* ``ttavo sweep|bench|tune …`` — dispatched lazily to ``ttavo_jax.sweep``,
  ``ttavo_jax.bench`` and ``ttavo_jax.tuning`` (``cli_main(argv) -> int``).

Bad input anywhere gives one line ``error: <file>: <key>: <message>`` on stderr and exit
code 2, before anything is simulated or written; files are written atomically, so an
earlier result is never left half overwritten.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2

# tta-vo with every SPEC §3 extension on (``ttavo paper``'s fourth run).
PAPER_EXTENSIONS: dict[str, Any] = {
    "risk_screening": "domain",
    "emergency": "max-clearance",
    "tether_constraint": "soft",
    "recovery_guard": True,
    "weight_speed": 0.5,
}
# The paper's Gazebo figures (§IV, SPEC §4).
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
EXTERNAL_COMMANDS = {
    "sweep": ("ttavo_jax.sweep", "Monte-Carlo sweeps over encounters and parameters"),
    "bench": ("ttavo_jax.bench", "throughput benchmark"),
    "tune": ("ttavo_jax.tuning", "gradient-based parameter tuning"),
}


class UsageError(Exception):
    """A command-line error: ``error: <file>: <key>: <message>``."""

    def __init__(self, file: str, key: str, message: str):
        self.file, self.key, self.message = file, key, " ".join(str(message).split())
        super().__init__(f"{file}: {key}: {self.message}")


class _Parser(argparse.ArgumentParser):
    """argparse, but errors raise UsageError instead of printing usage and exiting."""

    def error(self, message: str):  # noqa: D401 - argparse API
        key = "(arguments)"
        if message.startswith("argument "):
            key, _, message = message[len("argument ") :].partition(": ")
        raise UsageError("command line", key, f"{message} (see `{self.prog} --help`)")


def _fail(err: Exception) -> int:
    print(f"error: {err}", file=sys.stderr)
    return EXIT_USAGE


# --------------------------------------------------------------------------------------
# Output helpers.


def _check_output(path: Path, option: str) -> None:
    """Fail before simulating if ``path`` cannot be written."""
    if path.is_dir():
        raise UsageError(str(path), option, "is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(str(path), option, f"directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(
            str(path), option, f"directory {str(parent)!r} is not writable"
        )


def _save_figure(fig, path: Path, option: str) -> None:
    import io

    from ttavo_jax.scenarios import atomic_write

    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip(".") or "png", dpi=130)
    try:
        atomic_write(path, buffer.getvalue())
    except OSError as err:
        raise UsageError(str(path), option, err.strerror or str(err)) from None


def _write(path: Path, option: str, write) -> None:
    try:
        write()
    except OSError as err:
        raise UsageError(str(path), option, err.strerror or str(err)) from None


def _fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}f}"


def format_metrics(summary: dict[str, Any]) -> str:
    """The SPEC §6 per-run metrics as aligned text lines."""
    per = summary["d_bd_min_per_obstacle"]
    vessels = "  ".join(f"vessel {i + 1}: {_fmt(v)}" for i, v in enumerate(per))
    rows = [
        ("d_bd,min [m]", f"{vessels}  (min {_fmt(summary['d_bd_min'])})"),
        ("m_tet,min [m]", _fmt(summary["m_tet_min"])),
        ("L_max reached [m]", _fmt(summary["tether_length_max"])),
        ("time in release [s]", _fmt(summary["release_time"], 1)),
        ("emergency steps", _fmt(summary["emergency_steps"])),
        ("hull clearance min [m]", _fmt(summary["hull_clearance_min"])),
        (
            "tracking error [m]",
            f"mean {_fmt(summary['tracking_error_mean'])}  "
            f"max {_fmt(summary['tracking_error_max'])}",
        ),
        ("safe", _fmt(summary["safe"])),
    ]
    return "\n".join(f"  {name:<24}{value}" for name, value in rows)


# --------------------------------------------------------------------------------------
# Running one scenario.


def _enable_x64(enable: bool) -> None:
    if enable:
        import jax

        jax.config.update("jax_enable_x64", True)


def metrics_summary(metrics: Any, n_obstacles: int) -> dict[str, Any]:
    """Per-run metrics (SPEC §6) of ONE run as JSON-able Python values.

    Only the first ``n_obstacles`` (active) slots are reported in
    ``d_bd_min_per_obstacle``; with no obstacle ``d_bd_min`` and
    ``hull_clearance_min`` are None (no encounter) and count as safe.
    """
    import numpy as np

    per = [float(x) for x in np.asarray(metrics.d_bd_min)[:n_obstacles]]
    d_bd_min = min(per) if per else None
    m_tet_min = float(metrics.m_tet_min)
    hull = float(metrics.hull_clearance_min) if n_obstacles else None
    return {
        "d_bd_min_per_obstacle": per,
        "d_bd_min": d_bd_min,
        "m_tet_min": m_tet_min,
        "tether_length_max": float(metrics.tether_length_max),
        "release_time": float(metrics.release_time),
        "emergency_steps": int(metrics.emergency_steps),
        "hull_clearance_min": hull,
        "tracking_error_mean": float(metrics.tracking_error_mean),
        "tracking_error_max": float(metrics.tracking_error_max),
        "steps": int(metrics.steps),
        "safe": bool((d_bd_min is None or d_bd_min > 0) and m_tet_min > 0),
    }


def simulate_spec(spec, record: bool = True):
    """Build and roll out a ScenarioSpec: (Simulation, trajectory, metrics summary)."""
    import jax

    from ttavo_jax.sim.rollout import rollout
    from ttavo_jax.scenarios import build

    sim = build(spec)
    traj, metrics = rollout(
        sim.config, sim.params, sim.scenario, sim.n_steps, sim.model, record
    )
    traj, metrics = jax.device_get((traj, metrics))
    return sim, traj, metrics_summary(metrics, sim.n_obstacles)


def cmd_simulate(args: argparse.Namespace) -> int:
    from ttavo_jax.scenarios import (
        BUILTIN_PREFIX,
        apply_overrides,
        load_builtin,
        load_params_file,
        load_scenario,
        parse_assignment,
        save_trajectory,
        trajectory_arrays,
    )

    scenario_file = str(args.scenario)
    if scenario_file.startswith(BUILTIN_PREFIX):
        spec = load_builtin(scenario_file[len(BUILTIN_PREFIX) :])
    else:
        spec = load_scenario(scenario_file)
    overrides = []
    if args.params:
        overrides.append((str(args.params), load_params_file(args.params)))
    if args.set:
        overrides.append(("--set", dict(parse_assignment(s) for s in args.set)))
    spec = apply_overrides(spec, scenario_file, overrides, args.planner, args.model)

    stem = Path(scenario_file.removeprefix(BUILTIN_PREFIX)).stem
    out = Path(args.out) if args.out else Path(stem + ".npz")
    _check_output(out, "--out")
    plot = Path(args.plot) if args.plot else None
    if plot is not None:
        _check_output(plot, "--plot")
        if plot.resolve() == out.resolve():
            raise UsageError(str(plot), "--plot", "same path as --out")
    _enable_x64(args.x64)

    start = time.perf_counter()
    sim, traj, summary = simulate_spec(spec)
    elapsed = time.perf_counter() - start
    arrays = trajectory_arrays(traj, sim, spec, summary)
    _write(out, "--out", lambda: save_trajectory(out, arrays))

    print(
        f"{scenario_file}: planner {spec.planner}, model {spec.model}, "
        f"{sim.n_steps} steps ({spec.duration:g} s at dt {spec.dt:g} s), "
        f"{len(spec.obstacles)} obstacle(s), {elapsed:.1f} s wall"
    )
    print(format_metrics(summary))
    print(f"trajectory written to {out}")
    if plot is not None:
        from ttavo_jax.plotting import run_figure

        title = f"{Path(scenario_file).name}, {spec.planner}"
        _save_figure(run_figure(arrays, title=title), plot, "--plot")
        print(f"figure written to {plot}")
    return EXIT_OK


# --------------------------------------------------------------------------------------
# The paper's experiment.


def paper_runs() -> dict[str, Any]:
    """The four runs of ``ttavo paper``: name → ScenarioSpec."""
    from ttavo_jax.scenarios import paper_scenario

    return {
        "basic-vo": paper_scenario("basic-vo"),
        "planar-vo": paper_scenario("planar-vo"),
        "tta-vo": paper_scenario("tta-vo"),
        "tta-vo+ext": paper_scenario("tta-vo").replace(params=dict(PAPER_EXTENSIONS)),
    }


def _file_stem(name: str) -> str:
    return name.replace("+", "_")


def format_paper_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown table: our four runs beside the paper's Gazebo figures."""
    head = (
        "| run | d_bd,min v1 [m] | v2 [m] | v3 [m] | d_bd,min all [m] | m_tet,min [m] "
        "| L_max [m] | release [s] | emergency steps | hull min [m] | safe |"
    )
    rule = "|" + "---|" * 11
    lines = [head, rule]

    def row(name: str, r: dict[str, Any]) -> str:
        per = list(r.get("d_bd_min_per_obstacle", [])) + [None] * 3
        cells = [
            name,
            *(_fmt(v) for v in per[:3]),
            _fmt(r.get("d_bd_min")),
            _fmt(r.get("m_tet_min")),
            _fmt(r.get("tether_length_max"), 1),
            _fmt(r.get("release_time"), 1),
            _fmt(r.get("emergency_steps")),
            _fmt(r.get("hull_clearance_min")),
            _fmt(r.get("safe")),
        ]
        return "| " + " | ".join(cells) + " |"

    for name in ("basic-vo", "planar-vo", "tta-vo"):
        lines.append(row(f"paper {name} (Gazebo)", PAPER_FIGURES[name]))
        lines.append(row(f"ours {name}", results[name]))
    if "tta-vo+ext" in results:
        lines.append(row("ours tta-vo + all §3 extensions", results["tta-vo+ext"]))
    return "\n".join(lines)


def cmd_paper(args: argparse.Namespace) -> int:
    from ttavo_jax import plotting
    from ttavo_jax.scenarios import (
        atomic_write,
        dumps_scenario,
        params_record,
        save_trajectory,
        trajectory_arrays,
    )

    out_dir = Path(args.out)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(str(out_dir), "--out", "exists and is not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(str(out_dir), "--out", err.strerror or str(err)) from None
    if not os.access(out_dir, os.W_OK):
        raise UsageError(str(out_dir), "--out", "directory is not writable")
    _enable_x64(args.x64)

    runs = paper_runs()
    trajectories: dict[str, dict[str, Any]] = {}
    results: dict[str, dict[str, Any]] = {}
    for name, spec in runs.items():
        start = time.perf_counter()
        sim, traj, summary = simulate_spec(spec)
        arrays = trajectory_arrays(traj, sim, spec, summary)
        path = out_dir / f"traj_{_file_stem(name)}.npz"
        _write(path, "--out", lambda p=path, a=arrays: save_trajectory(p, a))
        summary["mechanisms"] = plotting.category_counts(arrays)
        summary["wall_s"] = round(time.perf_counter() - start, 2)
        trajectories[name], results[name] = arrays, summary
        print(f"{name:<12} done in {summary['wall_s']:.1f} s -> {path}", flush=True)

    figures = {
        "fig5b_trajectories_tta-vo.png": plotting.trajectory_figure(
            trajectories["tta-vo"], title="tta-vo (paper configuration), every 10 s"
        ),
        "fig5b_trajectories_tta-vo_ext.png": plotting.trajectory_figure(
            trajectories["tta-vo+ext"], title="tta-vo + all SPEC §3 extensions"
        ),
        "fig5b_trajectories_planar-vo.png": plotting.trajectory_figure(
            trajectories["planar-vo"], title="planar-vo, every 10 s"
        ),
        "fig5b_trajectories_basic-vo.png": plotting.trajectory_figure(
            trajectories["basic-vo"], title="basic-vo, every 10 s"
        ),
        "fig6a_tether_length.png": plotting.tether_length_figure(
            {k: trajectories[k] for k in ("tta-vo", "tta-vo+ext", "planar-vo")}
        ),
        "fig6b_boundary_distance.png": plotting.boundary_distance_figure(
            trajectories["tta-vo"],
            title="d_bd per vessel, tta-vo (paper configuration)",
            reference=PAPER_FIGURES["tta-vo"]["d_bd_min_per_obstacle"],
        ),
        "fig6b_boundary_distance_ext.png": plotting.boundary_distance_figure(
            trajectories["tta-vo+ext"],
            title="d_bd per vessel, tta-vo + all SPEC §3 extensions",
            reference=PAPER_FIGURES["tta-vo"]["d_bd_min_per_obstacle"],
        ),
        "fig7_ablation.png": plotting.ablation_figure(
            trajectories["basic-vo"],
            trajectories["planar-vo"],
            trajectories["tta-vo"],
            paper={
                "basic-vo": -2.73,
                "planar-vo": 3.48,
                "planar-vo m_tet": -3.27,
                "tta-vo m_tet": 2.55,
            },
        ),
        "failure_mechanisms.png": plotting.failure_figure(
            trajectories["tta-vo"],
            title="failure mechanisms, tta-vo (paper configuration)",
        ),
        "failure_mechanisms_ext.png": plotting.failure_figure(
            trajectories["tta-vo+ext"],
            title="tta-vo + all SPEC §3 extensions",
        ),
    }
    for filename, fig in figures.items():
        _save_figure(fig, out_dir / filename, "--out")

    summary = {
        "scenario": dumps_scenario(runs["tta-vo"]),
        "extensions": PAPER_EXTENSIONS,
        "paper": PAPER_FIGURES,
        "runs": {
            name: {**results[name], "params": params_record(runs[name])}
            for name in runs
        },
        "figures": sorted(figures),
    }
    table = format_paper_table(results)
    for filename, text in (
        ("summary.json", json.dumps(summary, indent=2) + "\n"),
        ("table.md", table + "\n"),
    ):
        path = out_dir / filename
        _write(path, "--out", lambda p=path, s=text: atomic_write(p, s.encode()))
    print()
    print(table)
    print(f"\nfigures, trajectories, summary.json and table.md written to {out_dir}/")
    return EXIT_OK


# --------------------------------------------------------------------------------------
# Lazily dispatched subcommands.


def dispatch_external(command: str, argv: Sequence[str]) -> int:
    """Run ``ttavo <command> …`` through ``<module>.cli_main(argv)``."""
    from ttavo_jax.scenarios import ScenarioError

    module_name, _ = EXTERNAL_COMMANDS[command]
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        print(
            f"error: ttavo {command}: {module_name} is not available "
            f"in this installation ({err})",
            file=sys.stderr,
        )
        return EXIT_USAGE
    entry = getattr(module, "cli_main", None)
    if entry is None:
        print(f"error: ttavo {command}: {module_name} has no cli_main", file=sys.stderr)
        return EXIT_USAGE
    try:
        code = entry(list(argv))
    except (ScenarioError, UsageError) as err:
        return _fail(err)
    return EXIT_OK if code is None else int(code)


def build_parser() -> argparse.ArgumentParser:
    from ttavo_jax.core.types import MODELS, PLANNERS

    parser = _Parser(
        prog="ttavo",
        description="TTA-VO tether-aware collision avoidance for USV–HROV systems "
        "(JAX batch evaluator).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "simulate",
        help="run one scenario file, write the trajectory and print the metrics",
        description="Run one scenario file (SPEC §7) closed loop; write the trajectory "
        "(.npz) and print the SPEC §6 metrics.",
    )
    sim.add_argument(
        "scenario",
        metavar="SCENARIO.toml",
        help="scenario file, or builtin:NAME for one shipped with the package "
        "(builtin:paper)",
    )
    sim.add_argument("--planner", choices=PLANNERS, help="override the file's planner")
    sim.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a SPEC §4 parameter (or planner/model); VALUE is a TOML "
        "scalar; repeatable; wins over --params and the file",
    )
    sim.add_argument("--model", choices=MODELS, help="override the USV model")
    sim.add_argument(
        "--params",
        metavar="PARAMS.toml",
        help="TOML file whose [params] table overrides the scenario's",
    )
    sim.add_argument(
        "--out", metavar="TRAJ.npz", help="trajectory file (default: ./<scenario>.npz)"
    )
    sim.add_argument("--plot", metavar="FIG.png", help="also write a summary figure")
    sim.add_argument("--x64", action="store_true", help="compute in float64")
    sim.set_defaults(func=cmd_simulate)

    paper = sub.add_parser(
        "paper",
        help="the paper's scenario: ablation variants, figures, table",
        description="Run the built-in paper scenario (SPEC §4) with basic-vo, "
        "planar-vo and tta-vo in the paper's configuration and tta-vo with every "
        "SPEC §3 extension; write figures, trajectories, summary.json and table.md.",
    )
    paper.add_argument(
        "--out",
        default="paper_out",
        metavar="DIR",
        help="output directory (default: paper_out)",
    )
    paper.add_argument("--x64", action="store_true", help="compute in float64")
    paper.set_defaults(func=cmd_paper)

    for name, (module, text) in EXTERNAL_COMMANDS.items():
        sub.add_parser(name, help=f"{text} (runs {module}.cli_main)", add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ttavo`` console script; returns the exit code."""
    from ttavo_jax.scenarios import ScenarioError

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in EXTERNAL_COMMANDS:
        return dispatch_external(argv[0], argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        return _fail(err)
    except SystemExit as exit_:  # --help
        return int(exit_.code or 0)
    try:
        return args.func(args)
    except (ScenarioError, UsageError) as err:
        return _fail(err)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
