"""``ttavo planners``: every planner that can be named, with its parameters."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    """Add ``planners`` to the ``ttavo`` parser tree."""
    p = subparsers.add_parser(
        "planners",
        help="list the planners (built-in and installed) with their parameters",
        description="List the built-in planners and those installed under the "
        "'ttavo_jax.planners' entry-point group, with their parameters "
        "(docs/planners.md). Name a plug-in by reference to describe it too.",
    )
    p.add_argument(
        "reference",
        nargs="*",
        metavar="PLANNER",
        help="also describe these (package.module:object or path/to/file.py:object)",
    )
    p.set_defaults(run=run)


def describe(name: str, planner) -> list[str]:
    """Text lines describing one planner."""
    flags = ["differentiable"] if planner.differentiable else []
    if planner.batch_step is not None:
        flags.append("batched step")
    if getattr(planner, "relaxation", None) is not None:
        flags.append(f"tunable through {planner.relaxation.name}")
    head = f"{name}: {planner.description or planner.name}"
    lines = [head + (f" [{', '.join(flags)}]" if flags else "")]
    for spec in planner.params:
        bounds = f"[{spec.lower:g}, {spec.upper:g}]"
        lines.append(
            f"    {spec.name} = {spec.default:g} {spec.unit}  {bounds}  {spec.doc}"
        )
    if planner.reads:
        lines.append(f"    reads §4 parameters: {', '.join(planner.reads)}")
    if not planner.params and not planner.reads:
        lines.append("    (no parameters of its own)")
    return lines


def run(args: argparse.Namespace) -> int:
    """Print every known planner (and the named references); PlannerError if one
    cannot be loaded."""
    from ttavo_jax.planners.registry import known, load

    names = list(known()) + [r for r in args.reference if r not in known()]
    for name in names:
        print("\n".join(describe(name, load(name))))
    return 0
