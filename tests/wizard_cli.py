"""The calibration wizard's and ``validate``'s command lines, run in this process on their own parsers."""

from __future__ import annotations

import argparse
import io

from rich.console import Console

from cell.calibrate_command import add_calibrate_parser, add_validate_parser


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="rebar-cell")
    sub = parser.add_subparsers(dest="command", required=True)
    add_calibrate_parser(sub)
    add_validate_parser(sub)
    return parser.parse_args(list(argv))


def run_command(*argv: str, answers: list[str] | None = None) -> tuple[int, str, list[str]]:
    """Run a command; returns (exit code, printed text, the answers left unused)."""
    out = io.StringIO()
    args = parse(*argv)
    remaining = list(answers or [])

    def answer(prompt: str) -> str:
        if not remaining:
            raise EOFError
        return remaining.pop(0)

    code = args.handler(args, input_fn=answer, console=Console(file=out, width=200))
    return code, out.getvalue(), remaining
