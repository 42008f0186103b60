"""``rebar-cell``: the operator's and integrator's command line.

Each subcommand lives in its own module; this file only wires them up, so that ``rebar-cell --help``
stays fast and a missing optional SDK only breaks the command that needs it.

Conventions every subcommand keeps: results on stdout, everything else (progress, warnings, questions,
errors) on stderr; an error is one line on stderr and a non-zero exit (2 for bad input).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import Any, NoReturn

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, with where to look for help (argparse's default prints the usage first)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def package_version() -> str:
    try:
        return version("rebar-cell")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown"


@dataclass(frozen=True)
class Command:
    """One subcommand: the module that defines it, its function that adds its parser, and its help line."""

    module: str
    add_parser: str
    help: str


COMMANDS: dict[str, Command] = {
    "run": Command("cell.run_command", "add_run_parser", "run a tying job (the simulated cell by default)"),
    "report": Command("cell.report_command", "add_report_parser", "draw a run folder's report.png"),
    "detect": Command("cell.detect_command", "add_detect_parser", "detect rebar crossings in capture folders"),
    "record": Command("cell.record_command", "add_record_parser", "save camera frames as capture folders"),
    "replay": Command("cell.replay_command", "add_replay_parser", "re-detect a run's captures offline (post-mortem)"),
    "calibrate": Command("cell.calibrate_command", "add_calibrate_parser",
                         "calibration wizard: intrinsics, probe alignment, hand-eye, validation, save"),
    "validate": Command("cell.calibrate_command", "add_validate_parser",
                        "check a calibration on the mat: displacement test and probe-touch check"),
}
"""Every subcommand, in the order ``--help`` lists them. A command's module (and what it imports: the
simulator, OpenCV, rerun) is imported only when that command is parsed, so ``--help`` and ``--version``
answer at once."""


class _HelpFromTable:
    """The subparsers action, handing each command's help line from ``COMMANDS`` to ``add_parser``."""

    def __init__(self, sub: Any) -> None:
        self._sub = sub

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        parser: argparse.ArgumentParser = self._sub.add_parser(name, help=COMMANDS[name].help, **kwargs)
        return parser


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``only``, that command's parser in full and every other one as its
    name and help line (enough to list it, and to parse a command line that names ``only``)."""
    parser = _Parser(prog="rebar-cell", description="Find, order and tie the crossings of a rebar mat.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, command in COMMANDS.items():
        if only is None or name == only:
            getattr(import_module(command.module), command.add_parser)(_HelpFromTable(sub))
        else:
            sub.add_parser(name, help=command.help)
    for name, command_parser in sub.choices.items():  # no description of its own: its help line
        if not command_parser.description:
            command_parser.description = COMMANDS[name].help
    return parser


def _command_named(argv: Sequence[str]) -> str | None:
    """The subcommand a command line names: its first word that is not an option (the top level has no
    option that takes a value)."""
    return next((word for word in argv if not word.startswith("-")), None)


def main(argv: Sequence[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    named = _command_named(words)
    parser = build_parser(only=named if named in COMMANDS else "")
    args = parser.parse_args(words)
    handler = getattr(args, "handler", None) or args.func
    try:
        code: int = handler(args)
    except KeyboardInterrupt:
        print(f"rebar-cell {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


if __name__ == "__main__":
    sys.exit(main())
