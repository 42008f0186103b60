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
from importlib.metadata import PackageNotFoundError, version
from typing import NoReturn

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rebar-cell", description="Find, order and tie the crossings of a rebar mat.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    from cell.run_command import add_run_parser

    add_run_parser(sub)

    from cell.report_command import add_report_parser

    add_report_parser(sub)

    from cell.detect_command import add_detect_parser

    add_detect_parser(sub)

    from cell.record_command import add_record_parser

    add_record_parser(sub)

    from cell.replay_command import add_replay_parser

    add_replay_parser(sub)

    from cell.calibrate_command import add_calibrate_parser, add_validate_parser

    add_calibrate_parser(sub)
    add_validate_parser(sub)

    for command in sub.choices.values():  # a subcommand that gives no description of its own shows its help line
        if not command.description:
            command.description = next((a.help for a in sub._choices_actions if a.dest == command.prog.split()[-1]),
                                       None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None) or args.func
    try:
        code: int = handler(args)
    except KeyboardInterrupt:
        print(f"rebar-cell {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


if __name__ == "__main__":
    sys.exit(main())
