"""``ttavo avoid``: could any USV motion have been safe in this encounter?

Prints the encounter's class (avoidable with a certificate, unavoidable with a proof,
or undecided) and writes the reference trajectory (docs/avoidability.md). Bad input is
handled as for ``ttavo simulate``: one line, exit code 2, before any computation.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ttavo_jax.core.names import MODELS


def register(subparsers) -> None:
    """Add ``avoid`` to the ``ttavo`` parser tree."""
    p = subparsers.add_parser(
        "avoid",
        help="is the encounter avoidable? certificate trajectory or proof",
        description="Classify one scenario as avoidable (a safe USV and tether "
        "trajectory within the vehicle and tether limits, verified in float64), "
        "unavoidable (a proof) or undecided; write the reference trajectory.",
    )
    p.add_argument(
        "scenario",
        metavar="SCENARIO",
        help="scenario file (.toml), builtin:NAME or "
        "a trajectory file (.npz) whose scenario is classified",
    )
    p.add_argument(
        "--out",
        metavar="REF.npz",
        help="reference trajectory file (default: ./<scenario>_reference.npz)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FIG.png", help="also write a figure")
    p.add_argument(
        "--animate",
        metavar="REF.gif",
        help="also write an animation: the planner's run of the scenario beside the "
        "reference (.gif; .mp4 needs ffmpeg)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a docs/method.md §4 parameter (repeatable)",
    )
    p.add_argument("--params", metavar="PARAMS.toml", help="[params] overrides")
    p.add_argument("--model", choices=MODELS, help="override the USV model")
    p.add_argument("--x64", action="store_true", help="search in float64")
    p.add_argument(
        "--no-proof",
        action="store_true",
        help="skip the proof of unavoidability (certificate search only)",
    )
    p.set_defaults(run=run, planner=None)


def run(args: argparse.Namespace) -> int:
    """Run ``ttavo avoid``; ConfigError for bad input, before any computation."""
    from ttavo_jax.cli.simulate import animation_path, load_spec, output_paths
    from ttavo_jax.io.trajectory import save_trajectory
    from ttavo_jax.studies.avoid import avoid_spec, reference_arrays, summary_record
    from ttavo_jax.studies.run import figure_bytes, reported_as, write_file

    spec, x64, stem = load_spec(args)
    if not args.out:
        args.out = stem + "_reference.npz"
    out, plot, plot_format = output_paths(args, stem)
    anim, anim_format = animation_path(args, ("--out", out), ("--plot", plot))
    sim, result = avoid_spec(spec, x64=x64, prove=not args.no_proof)
    arrays = reference_arrays(result, sim, spec)
    with reported_as(out, "--out"):
        save_trajectory(out, arrays)
    if plot is not None:
        from ttavo_jax.studies.avoid import reference_figure

        fig = reference_figure(
            arrays, title=f"{Path(args.scenario).name}: {result.cls}"
        )
        write_file(plot, figure_bytes(fig, plot_format), "--plot")
    if anim is not None:
        from ttavo_jax.studies.avoid.figures import reference_animation

        title = f"{Path(args.scenario).name}: {result.cls}"
        data = reference_animation(spec, arrays, anim_format, x64, title)
        write_file(anim, data, "--animate")
    record = summary_record(result)
    if args.json:
        print(json.dumps(record))
        return 0
    print(f"{args.scenario}: {result.cls} ({result.seconds:.1f} s)")
    print(
        f"reference d_bd,min {result.d_bd_min:.3f} m, m_tet,min {result.m_tet_min:.3f} m"
    )
    print(f"argument: {result.proof.get('argument')}")
    print(f"reference trajectory written to {out}")
    if plot is not None:
        print(f"figure written to {plot}")
    if anim is not None:
        print(f"animation written to {anim}")
    return 0
