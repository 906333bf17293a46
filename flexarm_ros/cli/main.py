"""The ``flexarm`` command: one argparse program whose subcommands live in their own modules.

Each module in :data:`COMMAND_MODULES` exposes ``add_parser(subparsers)``, which registers one
top-level subcommand and sets ``func`` on every leaf parser to a function that takes the parsed
:class:`argparse.Namespace` and returns an exit code. :func:`main` dispatches to it.

Exit codes: the subcommand's own code; 2 for a usage error, a missing subcommand or a
:class:`~flexarm_ros.errors.FlexarmError` (printed as ``ERROR: <message>`` on stderr); 130 when
interrupted.

Run as the console script ``flexarm`` or as ``python -m flexarm_ros.cli.main``.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from flexarm_ros import __version__
from flexarm_ros.cli import analyze_cmd, bag_cmd, demo_cmd, model_cmd, tune_cmd
from flexarm_ros.errors import FlexarmError

if TYPE_CHECKING:
    from collections.abc import Sequence
    from types import ModuleType

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: Modules that each register one top-level subcommand through ``add_parser(subparsers)``.
COMMAND_MODULES: tuple[ModuleType, ...] = (model_cmd, demo_cmd, tune_cmd, analyze_cmd, bag_cmd)


def build_parser() -> argparse.ArgumentParser:
    """Build the ``flexarm`` argument parser with the subcommands of :data:`COMMAND_MODULES`.

    Returns
    -------
    argparse.ArgumentParser
        The top-level parser; a parsed namespace of a complete command line has ``func``.
    """
    parser = argparse.ArgumentParser(
        prog="flexarm",
        description=(
            "Model-based design of a flexible-arm motion stage (Goubej et al., Appl. Sci. 2021, "
            "11, 3689). SI units; angular frequencies in rad/s."
        ),
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the selected subcommand.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``None`` means ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit code: the subcommand's; 2 on a usage error, a missing subcommand or a
        :class:`~flexarm_ros.errors.FlexarmError`; 0 after ``--help``/``--version``;
        130 on KeyboardInterrupt.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except SystemExit as err:  # --help, --version and usage errors; keep main() returning
        code = err.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(func(args))
    except FlexarmError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
