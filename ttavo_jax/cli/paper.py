"""``ttavo paper``: the paper's experiment (:mod:`ttavo_jax.studies.run.paper`)."""

from __future__ import annotations

import argparse

from ttavo_jax.core.names import MODELS


def register(subparsers) -> None:
    """Add ``paper`` to the ``ttavo`` parser tree."""
    p = subparsers.add_parser(
        "paper",
        help="the paper's scenario: ablation variants, figures, table",
        description="Run the built-in paper scenario (docs/method.md §4) with "
        "basic-vo, planar-vo and tta-vo in the paper's configuration and tta-vo with "
        "every docs/method.md §3 extension; write figures, trajectories, "
        "summary.json and table.md.",
    )
    p.add_argument(
        "--out",
        default="paper_out",
        metavar="DIR",
        help="output directory (default: paper_out)",
    )
    p.add_argument(
        "--planner",
        action="append",
        default=[],
        metavar="P",
        help="also run this planner on the paper scenario (a name, "
        "package.module:object or path/to/file.py:object); repeatable",
    )
    p.add_argument("--x64", action="store_true", help="compute in float64")
    p.add_argument(
        "--model",
        choices=MODELS,
        default=None,
        help="USV model of every run (default: the paper scenario's, kinematic)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run ``ttavo paper``; ConfigError if ``--out`` cannot be written."""
    from ttavo_jax.config.planner_ref import planner_reference
    from ttavo_jax.studies.run import run_paper

    planners = tuple(
        planner_reference("command line", "--planner", p) for p in args.planner
    )
    summary = run_paper(
        args.out,
        x64=args.x64,
        log=lambda line: print(line, flush=True),
        planners=planners,
        model=args.model,
    )
    print()
    print(summary["table"])
    print(f"\nfigures, trajectories, summary.json and table.md written to {args.out}/")
    return 0
