"""``rebar-cell``: the operator's and integrator's command line.

Each subcommand lives in its own module; this file only wires them up, so that ``rebar-cell --help``
stays fast and a missing optional SDK only breaks the command that needs it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rebar-cell", description="Find, order and tie the crossings of a rebar mat.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    from cell.run_command import add_run_parser

    add_run_parser(sub)

    from cell.detect_command import add_detect_parser

    add_detect_parser(sub)

    from cell.record_command import add_record_parser

    add_record_parser(sub)

    from cell.replay_command import add_replay_parser

    add_replay_parser(sub)

    from cell.calibrate_command import add_calibrate_parser, add_validate_parser

    add_calibrate_parser(sub)
    add_validate_parser(sub)


    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None) or args.func
    code: int = handler(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
