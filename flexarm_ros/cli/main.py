"""The ``flexarm`` command: one argparse program whose subcommands live in their own modules.

Each module in :data:`COMMAND_MODULES` exposes ``add_parser(subparsers)``, which registers one
top-level subcommand and sets ``func`` on every leaf parser to a function that takes the parsed
:class:`argparse.Namespace` and returns an exit code. :func:`main` dispatches to it.

Exit codes: the subcommand's own code; 2 for a usage error, a missing subcommand or a
:class:`~flexarm_ros.errors.FlexarmError` (printed as ``ERROR: <message>`` on stderr); 1 for an
operating-system error (a path below an existing file, a directory that cannot be created, a
full disk: one ``ERROR:`` sentence naming the path) or when memory runs out; 130 when
interrupted; 141 (128 + SIGPIPE, what a shell reports for ``yes | head``) when the reader of
standard output has gone, e.g. ``flexarm model poles | head``: the rest of the output is
discarded quietly.

Run as the console script ``flexarm`` or as ``python -m flexarm_ros.cli.main``.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING

from flexarm_ros import __version__
from flexarm_ros.cli import analyze_cmd, bag_cmd, demo_cmd, model_cmd, tune_cmd
from flexarm_ros.errors import FlexarmError

if TYPE_CHECKING:
    from collections.abc import Sequence
    from types import ModuleType

__all__ = ["CLOSED_PIPE_EXIT", "COMMAND_MODULES", "build_parser", "main"]

#: Exit code when standard output is a pipe whose reader has exited (128 + SIGPIPE).
CLOSED_PIPE_EXIT = 141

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
        :class:`~flexarm_ros.errors.FlexarmError`; 1 on an :class:`OSError` or a
        :class:`MemoryError`; 0 after ``--help``/``--version``; 130 on KeyboardInterrupt;
        :data:`CLOSED_PIPE_EXIT` when standard output was closed by its reader.
    """
    try:
        code = _dispatch(argv)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
    except BrokenPipeError:
        _discard_stdout()
        return CLOSED_PIPE_EXIT
    return code


def _dispatch(argv: Sequence[str] | None) -> int:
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
    except BrokenPipeError:
        raise
    except OSError as err:
        print(f"ERROR: {_os_error_sentence(err)}", file=sys.stderr)
        return 1
    except MemoryError:
        print("ERROR: The command ran out of memory; reduce the problem size.", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _os_error_sentence(err: OSError) -> str:
    """One sentence for an operating-system error, naming the path(s) from the error."""
    reason = err.strerror or str(err)
    if isinstance(err, FileExistsError) and err.filename is not None:
        reason = "it exists and is not a directory"  # mkdir(exist_ok=True) on a file
    if err.filename is None:
        return f"{reason}."
    where = repr(os.fsdecode(err.filename))
    if err.filename2 is not None:
        where += f" -> {os.fsdecode(err.filename2)!r}"
    return f"Cannot use the path {where}: {reason}."


def _discard_stdout() -> None:
    """Point standard output at the null device so that the exit flush cannot fail again."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # replaced by a non-file (tests)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
