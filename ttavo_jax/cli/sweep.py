"""``ttavo sweep``: a Monte-Carlo safety sweep, or the export of one of its encounters.

``ttavo sweep [SWEEP.toml] [--out DIR] [--params P.toml] [--resume] [--export INDEX
[--point P]] [--devices N] [--coordinator HOST:PORT --num-processes P --process-id I]``.
Without SWEEP.toml (or with ``builtin:default``) it runs the built-in default sweep.
Bad input raises ConfigError (exit 2) before anything is written; Ctrl-C passes
KeyboardInterrupt on (exit 130) with every finished chunk kept for ``--resume``; a
failure of another process or of ``jax.distributed`` is exit 1.
"""

from __future__ import annotations

import argparse
import sys
import time

from ttavo_jax.config.kit import ConfigError

EXIT_OK, EXIT_FAILURE = 0, 1


def register(subparsers) -> None:
    """Add ``sweep`` to the ``ttavo`` parser tree."""
    p = subparsers.add_parser(
        "sweep",
        help="Monte-Carlo sweeps over encounters and parameters",
        description="Monte-Carlo safety sweep: randomised COLREGs encounters × a "
        "parameter grid. Without SWEEP.toml, runs the built-in default sweep.",
    )
    p.add_argument(
        "sweep",
        nargs="?",
        metavar="SWEEP.toml",
        help="sweep file, or builtin:default (the default when omitted)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="output directory (default sweep_out/<name>); with --export, the scenario "
        "file to write (default: stdout)",
    )
    p.add_argument(
        "--params",
        metavar="PARAMS.toml",
        help="[params] applied to every point (over the sweep's [params])",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue the sweep already in DIR"
    )
    p.add_argument(
        "--export",
        type=int,
        metavar="INDEX",
        help="write generated scenario INDEX as a scenario file instead of running",
    )
    p.add_argument(
        "--format",
        choices=("scenario", "maritime-schema"),
        default="scenario",
        help="with --export: a scenario file (TOML, default) or a maritime-schema "
        "traffic situation (JSON; needs the maritime extra)",
    )
    p.add_argument(
        "--point",
        default="0",
        metavar="P",
        help="with --export: parameter point (index or label, default 0)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _scale_options(p)
    p.set_defaults(run=run)


def _scale_options(p: argparse.ArgumentParser) -> None:
    scale = p.add_argument_group(
        "devices and processes",
        "Results are byte-identical whatever the device and process counts (which do "
        "not enter the config hash: a sweep may be resumed with other counts). A "
        "multi-process run needs DIR on a filesystem shared by every process; "
        "process 0 writes the merged results.",
    )
    scale.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help="local devices that run chunks concurrently (default: all)",
    )
    scale.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="multi-process run: address of process 0's jax.distributed coordinator "
        "(or TTAVO_COORDINATOR; JAX_COORDINATOR_ADDRESS, Slurm steps and Open MPI "
        "jobs are detected without it)",
    )
    scale.add_argument(
        "--num-processes",
        type=int,
        metavar="P",
        help="with --coordinator: number of processes (or TTAVO_NUM_PROCESSES)",
    )
    scale.add_argument(
        "--process-id",
        type=int,
        metavar="I",
        help="with --coordinator: this process's index 0..P-1 (or TTAVO_PROCESS_ID)",
    )


def _start_processes(args: argparse.Namespace) -> None:
    """``jax.distributed`` from the flags / environment (before any computation)."""
    from ttavo_jax.sim import sharding

    try:
        sharding.initialize_distributed(
            args.coordinator, args.num_processes, args.process_id
        )
    except ValueError as err:
        key, _, message = str(err).partition(": ")
        where = "command line" if key.startswith("--") else "environment"
        raise ConfigError(where, key, message) from None


def _export(sweep, args: argparse.Namespace) -> int:
    from ttavo_jax.io.atomic import atomic_write
    from ttavo_jax.studies.sweep import export_scenario

    if args.resume:
        raise ConfigError("command line", "--resume", "not with --export")
    text = export_scenario(sweep, args.export, sweep.point_index(args.point))
    if args.format == "maritime-schema":
        from ttavo_jax.config.kit import loads_toml
        from ttavo_jax.config.maritime import dumps_situation
        from ttavo_jax.config.scenario import parse_scenario

        spec = parse_scenario(loads_toml(text, "--export"), "--export")
        text = dumps_situation(spec, f"{sweep.name} scenario {args.export}")
    if not args.out:
        sys.stdout.write(text)
        return EXIT_OK
    try:
        atomic_write(args.out, text)
    except OSError as err:
        raise ConfigError(args.out, "--out", err.strerror or str(err)) from None
    print(f"scenario {args.export} written to {args.out}", file=sys.stderr)
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    """Run ``ttavo sweep``; the exit code (ConfigError for bad input)."""
    from pathlib import Path

    from ttavo_jax.config.sweep import load_sweep

    sweep = load_sweep(args.sweep, args.params)
    if args.export is not None:
        return _export(sweep, args)
    if args.format != "scenario":
        raise ConfigError("command line", "--format", "only with --export")
    if args.devices is not None and args.devices < 1:
        raise ConfigError(
            "command line", "--devices", f"must be ≥ 1, got {args.devices}"
        )
    import jax

    from ttavo_jax.sim import sharding
    from ttavo_jax.studies.sweep import run_sweep

    out = Path(args.out) if args.out else Path("sweep_out") / sweep.name
    start = time.perf_counter()
    try:
        # The sweep is validated (pure Python, no JAX computation so far): start the
        # multi-process runtime before anything touches a device.
        _start_processes(args)
        result = run_sweep(
            sweep,
            out,
            resume=args.resume,
            progress=not args.no_progress,
            devices=args.devices,
        )
    except sharding.DistributedError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_FAILURE
    if result is None:
        print(
            f"sweep {sweep.name!r}: process {jax.process_index()} of "
            f"{jax.process_count()} done; process 0 writes the results in {out}/",
            file=sys.stderr,
        )
        return EXIT_OK
    print(_done_line(result, out, time.perf_counter() - start))
    return EXIT_OK


def _done_line(result, out, wall_s: float) -> str:
    """The closing line (stdout): the sweep's wall time from the start of the runs to
    the last output (classification included), then the runs' own time and rate."""
    sweep, t = result.sweep, result.timing
    rate = [g["runs_per_s"] for g in t["groups"] if g["runs_per_s"]]
    scale = t["num_processes"] > 1 or len(t["devices"]) > 1
    parts = [f"runs {t['total_s']:.1f} s"]
    if rate:
        parts[0] += f" at {min(rate):.1f}–{max(rate):.1f} runs/s"
    if "avoidability_s" in t:
        parts.append(f"classification {t['avoidability_s']:.1f} s")
    return (
        f"sweep {sweep.name!r}: {len(sweep.points)} point(s) × {sweep.scenarios} "
        f"scenario(s), {sweep.n_steps} steps each, {wall_s:.1f} s wall "
        f"({', '.join(parts)})"
        + (
            f" on {t['num_processes']} process(es) × {len(t['devices'])} device(s)"
            if scale
            else ""
        )
        + f"; results in {out}/"
    )
