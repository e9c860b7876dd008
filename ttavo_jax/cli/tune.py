"""``ttavo tune [CONFIG.toml] [--out DIR] [--quiet] [--resume | --overwrite]``.

Tunes a planner's parameters by gradient descent through a differentiable planner (a
plug-in's own step, or TTA-VO's soft relaxation;
:func:`ttavo_jax.studies.tune.run_tuning`); without CONFIG.toml it runs the built-in
default (``ttavo_jax/config/defaults/tune.toml``). A non-empty ``--out`` is refused
unless ``--resume`` or ``--overwrite`` says what to do with it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "gradient-based parameter tuning"


def register(subparsers) -> None:
    """Add the ``tune`` subparser (``set_defaults(run=run)``)."""
    p = subparsers.add_parser(
        "tune",
        help=HELP,
        description="Tune a planner's parameters (§4 keys or its own declared ones) "
        "by gradient descent through a differentiable planner (its own step, or "
        "TTA-VO's soft relaxation) on randomised encounters; evaluate with the "
        "planner itself on held-out encounters. Without CONFIG.toml, runs the "
        "built-in default.",
    )
    p.add_argument("config", nargs="?", metavar="CONFIG.toml", help="tuning file")
    p.add_argument(
        "--out", metavar="DIR", help="output directory (default tune-<name>)"
    )
    p.add_argument("--quiet", action="store_true", help="no per-iteration lines")
    existing = p.add_mutually_exclusive_group()
    existing.add_argument(
        "--resume",
        action="store_true",
        help="continue the tuning run in a non-empty DIR from its last finished "
        "iteration (same configuration required)",
    )
    existing.add_argument(
        "--overwrite",
        action="store_true",
        help="remove the tuning outputs found in a non-empty DIR and start afresh",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Load the tuning file, check ``--out``, tune, evaluate, write; exit code 0.

    Raises:
        ConfigError: bad file or output folder, before anything is computed.
        KeyboardInterrupt: passed through (``DIR`` keeps the finished iterations).
    """
    from ttavo_jax.config.tune import load_tune
    from ttavo_jax.studies.tune import run_tuning

    cfg = load_tune(args.config)
    out = Path(args.out) if args.out else Path(f"tune-{cfg.name}")
    run_tuning(
        cfg,
        out,
        verbose=not args.quiet,
        overwrite=args.overwrite,
        resume=args.resume,
    )
    return 0
