"""``ttavo simulate``: one closed-loop run of a scenario file.

Writes the trajectory file (docs/files.md) and prints the per-run metrics
(docs/method.md §6), or, with ``--json``, one JSON object with them at full
precision. ``SCENARIO`` is a scenario TOML file, ``builtin:NAME``, or a trajectory
``.npz`` whose embedded scenario is run again (in its recorded precision).
The output paths and the figure format are checked before anything is simulated.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.core.names import MODELS


def register(subparsers) -> None:
    """Add ``simulate`` to the ``ttavo`` parser tree."""
    p = subparsers.add_parser(
        "simulate",
        help="run one scenario file, write the trajectory and print the metrics",
        description="Run one scenario (docs/files.md) closed loop; write the "
        "trajectory (.npz) and print the metrics of docs/method.md §6.",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO",
        help="scenario file (.toml), builtin:NAME for one shipped with the package "
        "(see --list), or a trajectory file (.npz) to run its scenario again",
    )
    p.add_argument("--list", action="store_true", help="list the built-in scenarios")
    p.add_argument(
        "--planner",
        metavar="P",
        help="override the file's planner: a name (`ttavo planners`), "
        "package.module:object or path/to/file.py:object",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a docs/method.md §4 parameter (or planner/model); VALUE is a "
        "TOML scalar; repeatable; wins over --params and the file",
    )
    p.add_argument("--model", choices=MODELS, help="override the USV model")
    p.add_argument(
        "--params",
        metavar="PARAMS.toml",
        help="TOML file whose [params] table overrides the scenario's",
    )
    p.add_argument(
        "--out",
        metavar="TRAJ.npz",
        help="trajectory file (default: ./<scenario>.npz; ./<name>_rerun.npz for a "
        "trajectory input)",
    )
    p.add_argument("--plot", metavar="FIG.png", help="also write a summary figure")
    p.add_argument(
        "--animate",
        metavar="RUN.gif",
        help="also write an animation of the encounter (.gif; .mp4 needs ffmpeg)",
    )
    p.add_argument(
        "--x64",
        action="store_true",
        help="compute in float64 (a trajectory input reruns in its own precision)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (metrics at full precision) instead of text",
    )
    p.set_defaults(run=run)


def check_writable(path: Path, option: str) -> None:
    """ConfigError(path, option, why) unless a file can be created at ``path``.

    Creates and removes a probe file in the folder, so that folders that refuse
    writes whatever their mode bits say (``/proc``, read-only mounts) are caught.
    """
    if path.is_dir():
        raise ConfigError(str(path), option, "is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(
            str(path), option, f"directory {str(parent)!r} does not exist"
        )
    try:
        fd, probe = tempfile.mkstemp(
            dir=parent, prefix=f".{path.name}.", suffix=".probe"
        )
    except OSError as err:
        reason = err.strerror or str(err)
        raise ConfigError(
            str(path), option, f"directory {str(parent)!r} is not writable ({reason})"
        ) from None
    os.close(fd)
    os.unlink(probe)


def figure_format(path: Path) -> str:
    """The matplotlib format named by ``path``'s suffix (``png`` if none)."""
    from matplotlib.backend_bases import FigureCanvasBase

    fmt = path.suffix.lstrip(".").lower() or "png"
    supported = FigureCanvasBase.get_supported_filetypes()
    if fmt not in supported:
        raise ConfigError(
            str(path),
            "--plot",
            f"unsupported figure format {fmt!r} "
            f"(one of {', '.join(sorted(supported))})",
        )
    return fmt


def load_spec(args: argparse.Namespace):
    """The scenario to run, with the command line's overrides: (spec, x64, stem)."""
    from ttavo_jax.config.params import (
        apply_overrides,
        load_params_file,
        parse_assignment,
    )
    from ttavo_jax.config.scenario import BUILTIN_PREFIX
    from ttavo_jax.config.scenario_arg import load_scenario_arg
    from ttavo_jax.studies.run import trajectory_scenario

    name = str(args.scenario)
    x64 = bool(args.x64)
    stem = Path(name.removeprefix(BUILTIN_PREFIX)).stem
    if name.lower().endswith(".npz") and not name.startswith(BUILTIN_PREFIX):
        spec, recorded = trajectory_scenario(name)
        x64, stem = x64 or recorded, stem + "_rerun"
    else:
        spec = load_scenario_arg(name)
    overrides = []
    if args.params:
        overrides.append((str(args.params), load_params_file(args.params)))
    if args.set:
        overrides.append(("--set", dict(parse_assignment(s) for s in args.set)))
    spec = apply_overrides(spec, name, overrides, args.planner, args.model)
    return spec, x64, stem


def output_paths(args: argparse.Namespace, stem: str):
    """``(out, plot, plot_format)``, all checked before simulating."""
    out = Path(args.out) if args.out else Path(stem + ".npz")
    check_writable(out, "--out")
    if not args.plot:
        return out, None, None
    plot = Path(args.plot)
    fmt = figure_format(plot)
    check_writable(plot, "--plot")
    if plot.resolve() == out.resolve():
        raise ConfigError(str(plot), "--plot", "same path as --out")
    return out, plot, fmt


def animation_path(args: argparse.Namespace, *taken: tuple[str, Path | None]):
    """``(path, format)`` of ``--animate`` (``(None, None)`` without it), checked
    before simulating: the format, the folder, and no other output's path."""
    if not getattr(args, "animate", None):
        return None, None
    from ttavo_jax.studies.figures.animate import animation_format

    path = Path(args.animate)
    fmt = animation_format(path, "--animate")
    check_writable(path, "--animate")
    for option, other in taken:
        if other is not None and path.resolve() == other.resolve():
            raise ConfigError(str(path), "--animate", f"same path as {option}")
    return path, fmt


def list_builtins() -> int:
    from ttavo_jax.config.scenario import BUILTIN_PREFIX, builtin_scenarios

    for name in builtin_scenarios():
        print(BUILTIN_PREFIX + name)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``ttavo simulate``; ConfigError for bad input, before any simulation."""
    if args.list:
        return list_builtins()
    if args.scenario is None:
        raise ConfigError(
            "command line", "SCENARIO", "required (a .toml, builtin:NAME or .npz file)"
        )
    from ttavo_jax.io.trajectory import save_trajectory
    from ttavo_jax.studies.run import (
        dtype_name,
        figure_bytes,
        reported_as,
        run_arrays,
        simulate_spec,
        write_file,
    )

    spec, x64, stem = load_spec(args)
    out, plot, plot_format = output_paths(args, stem)
    anim, anim_format = animation_path(args, ("--out", out), ("--plot", plot))
    start = time.perf_counter()
    sim, traj, summary = simulate_spec(spec, x64=x64)
    elapsed = time.perf_counter() - start
    arrays = run_arrays(traj, sim, spec, summary, x64=x64)
    with reported_as(out, "--out"):
        save_trajectory(out, arrays)
    if plot is not None:
        from ttavo_jax.studies.figures import run_figure

        fig = run_figure(
            arrays, title=f"{Path(str(args.scenario)).name}, {spec.planner}"
        )
        write_file(plot, figure_bytes(fig, plot_format), "--plot")
    if anim is not None:
        from ttavo_jax.studies.figures.animate import animation_bytes

        title = f"{Path(str(args.scenario)).name}, {spec.planner}"
        data = animation_bytes([(spec.planner, arrays)], anim_format, title)
        write_file(anim, data, "--animate")
    if args.json:
        record = {
            "scenario": str(args.scenario),
            "planner": spec.planner,
            "model": spec.model,
            "n_steps": sim.n_steps,
            "dtype": dtype_name(x64),
            "wall_s": elapsed,
            "trajectory": str(out),
            "figure": None if plot is None else str(plot),
            "metrics": summary,
        }
        if anim is not None:
            record["animation"] = str(anim)
        print(json.dumps(record))
        return 0
    _print_text(args, spec, sim, summary, elapsed, out, plot)
    if anim is not None:
        print(f"animation written to {anim}")
    return 0


def _print_text(args, spec, sim, summary, elapsed, out, plot) -> None:
    from ttavo_jax.studies.run import format_metrics

    print(
        f"{args.scenario}: planner {spec.planner}, model {spec.model}, "
        f"{sim.n_steps} steps ({spec.duration:g} s at dt {spec.dt:g} s), "
        f"{len(spec.obstacles)} obstacle(s), {elapsed:.1f} s wall"
    )
    print(format_metrics(summary))
    print(f"trajectory written to {out}")
    if plot is not None:
        print(f"figure written to {plot}")
