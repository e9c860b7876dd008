"""The ``ttavo`` parser tree and entry point.

Each command lives in its own module ``ttavo_jax.cli.<command>`` with
``register(subparsers)`` (adds its subparser and ``set_defaults(run=run)``) and
``run(args) -> int``. The modules import their workflows inside ``run``, so building
the parser stays cheap.

One behaviour for every command: bad input anywhere (a file, an option, argparse's
own checks) is one line ``error: FILE: KEY: message`` on stderr and exit code 2, with
no traceback; Ctrl-C is one line ``interrupted`` and exit code 130 — for the ``ttavo``
command at any moment (:mod:`ttavo_jax.cli.launch`), for :func:`main` called in a
process wherever ``KeyboardInterrupt`` reaches it.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ttavo_jax.config.kit import ConfigError

EXIT_OK, EXIT_USAGE, EXIT_INTERRUPTED = 0, 2, 130
COMMANDS = ("simulate", "paper", "sweep", "tune", "bench", "avoid", "planners")
DESCRIPTION = (
    "TTA-VO tether-aware collision avoidance for USV-HROV systems "
    "(JAX batch evaluator)."
)


class Parser(argparse.ArgumentParser):
    """argparse, but an error raises ConfigError("command line", KEY, message)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        key = "(arguments)"
        if message.startswith("argument "):
            key, _, message = message[len("argument ") :].partition(": ")
        raise ConfigError("command line", key, f"{message} (see `{self.prog} --help`)")


def command_module(name: str):
    """``ttavo_jax.cli.<name>``, or None if it is absent (the command is left out)."""
    module_name = f"{__package__}.{name}"
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name == module_name:
            return None
        raise


def build_parser() -> Parser:
    """The whole ``ttavo`` parser tree (one subparser per command module)."""
    from ttavo_jax import __version__

    parser = Parser(prog="ttavo", description=DESCRIPTION)
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = command_module(name)
        if module is not None:
            module.register(sub)
    return parser


def _fail(err: ConfigError) -> int:
    print(f"error: {err}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: Sequence[str] | None = None) -> int:
    """``ttavo ARGV`` in this process; returns the exit code.

    :func:`dispatch`, with Ctrl-C (``KeyboardInterrupt``) as one line ``interrupted``
    and exit code 130. The ``ttavo`` command itself is
    :func:`ttavo_jax.cli.launch.ttavo`.
    """
    try:
        return dispatch(argv)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def dispatch(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run its command; returns the exit code.

    Applies :func:`ttavo_jax.runtime.deterministic_cpu` first, before JAX starts. Bad
    input is one line and exit code 2; ``KeyboardInterrupt`` is passed on.
    """
    from ttavo_jax.runtime import deterministic_cpu

    deterministic_cpu()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exit_:  # --help, --version
            return int(exit_.code or 0)
        if getattr(args, "run", None) is None:  # `ttavo` alone
            parser.print_help()
            return EXIT_OK
        code = args.run(args)
        return EXIT_OK if code is None else int(code)
    except ConfigError as err:
        return _fail(err)
