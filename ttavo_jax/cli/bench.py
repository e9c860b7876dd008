"""``ttavo bench``: closed-loop throughput or the per-part profile of one step
(``--profile``), both from :mod:`ttavo_jax.studies.bench`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.core.names import MODELS
from ttavo_jax.studies.bench import (
    DEFAULT_BATCHES,
    DEFAULT_CAPACITY,
    DEFAULT_SEED,
    DEFAULT_STEPS,
    NUMPY_SCENARIOS,
    PROFILE_BATCH,
)


def _batches(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of integers: {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError("batch sizes must be positive integers")
    return values


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError("must be ≥ 1")
    return value


def register(subparsers) -> None:
    """Add ``bench`` to the ``ttavo`` parser tree."""
    p = subparsers.add_parser(
        "bench",
        help="throughput benchmark",
        description="Closed-loop throughput (scenario-steps/s) of the batch engine on "
        "the paper configuration, against a plain NumPy loop; with --planner, the "
        "rollout speed of any planner beside the built-in tta-vo.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--batches",
        type=_batches,
        default=None,
        help="comma-separated batch sizes (default 1,64,1024,4096; with --planner "
        "1,64)",
    )
    p.add_argument(
        "--planner",
        metavar="P",
        default=None,
        help="instead of the table: time the rollout of planner P (a name or "
        "'module:object', see `ttavo planners`) beside the built-in tta-vo",
    )
    p.add_argument(
        "--steps",
        type=_positive,
        default=DEFAULT_STEPS,
        help=f"rollout steps K (default {DEFAULT_STEPS})",
    )
    p.add_argument(
        "--capacity",
        type=_positive,
        default=None,
        help=f"compaction slots per round (default min(batch, {DEFAULT_CAPACITY}))",
    )
    p.add_argument(
        "--repeats", type=_positive, default=3, help="timed repeats (≥ 3 recommended)"
    )
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument(
        "--numpy-scenarios",
        type=_positive,
        default=NUMPY_SCENARIOS,
        help="scenarios timed with the NumPy reference",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="instead of the table: time the parts of one step and count flops",
    )
    p.add_argument(
        "--profile-batch", type=_positive, default=PROFILE_BATCH, help="batch size"
    )
    p.add_argument(
        "--avoid",
        type=_positive,
        metavar="N",
        default=None,
        help="instead of the table: time the avoidability classification of the "
        "default sweep's first N encounters (docs/avoidability.md)",
    )
    p.add_argument(
        "--sweep",
        type=_positive,
        nargs="?",
        const=0,
        metavar="N",
        default=None,
        help="instead of the table: run the built-in default sweep (its first N "
        "encounters if N is given) and time its phases: compilation, runs, "
        "classification, outputs",
    )
    p.add_argument(
        "--model",
        choices=MODELS,
        default=None,
        help="USV model of the rollout rows (default kinematic); also time the "
        "vehicle model alone (usv-step rows) and report its share of a step",
    )
    p.add_argument(
        "--save-json", metavar="PATH", default=None, help="also write the JSON here"
    )
    p.set_defaults(run=run)


def _json_default(x: Any) -> Any:
    import jax
    import numpy as np

    if isinstance(x, np.generic | np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark or the profile, print the table (or ``--json``) and write
    ``--save-json``; ConfigError if ``--save-json`` cannot be written (checked first).
    """
    if args.save_json:
        from ttavo_jax.cli.simulate import check_writable

        check_writable(Path(args.save_json), "--save-json")
    import jax
    import jax.numpy as jnp

    from ttavo_jax.io.atomic import atomic_write

    dtype = jnp.float32 if args.dtype == "float32" else jnp.float64
    if args.planner is not None and (args.profile or args.avoid):
        raise ConfigError("command line", "--planner", "not with --profile or --avoid")
    if args.sweep is not None and (args.profile or args.avoid or args.planner):
        raise ConfigError(
            "command line", "--sweep", "not with --profile, --avoid or --planner"
        )

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    # float32 runs with x64 off: the kernels promote float32 inputs under x64.
    with jax.enable_x64(args.dtype == "float64"):
        if args.sweep is not None:
            from ttavo_jax.studies.bench.sweep import format_sweep, run_sweep_benchmark

            record = run_sweep_benchmark(args.sweep or None, log)
            text = format_sweep(record)
        elif args.avoid:
            from ttavo_jax.studies.bench import format_avoid, run_avoid_benchmark

            record = run_avoid_benchmark(args.avoid, log)
            text = format_avoid(record)
        elif args.planner is not None:
            from ttavo_jax.studies.bench.planner_speed import (
                PLANNER_BATCHES,
                format_planner_report,
                run_planner_benchmark,
            )

            record = run_planner_benchmark(
                args.planner,
                args.batches or list(PLANNER_BATCHES),
                args.steps,
                args.capacity,
                dtype,
                args.repeats,
                args.seed,
                log,
            )
            text = format_planner_report(record)
        elif args.profile:
            from ttavo_jax.studies.bench import format_profile, run_profile

            record = run_profile(
                args.profile_batch, args.steps, args.capacity, dtype, args.seed, log
            )
            text = format_profile(record)
        else:
            from ttavo_jax.studies.bench import format_report, run_benchmark

            record = run_benchmark(
                args.batches or list(DEFAULT_BATCHES),
                args.steps,
                args.capacity,
                dtype,
                args.repeats,
                args.seed,
                args.numpy_scenarios,
                log,
                model=args.model,
            )
            text = format_report(record)
    payload = json.dumps(record, indent=2, default=_json_default)
    if args.save_json:
        atomic_write(args.save_json, payload + "\n")
    print(payload if args.json else text)
    return 0
