"""``rebar-cell report RUN_DIR [--out PNG]``: draw (or redraw) the picture of a job from its run folder.

Every job writes its ``report.png`` at the end of each part; this command makes one for a run folder
from before that, or for one whose job was killed before its part ended.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cell.report import REPORT_FILE, render_report
from cell.report_data import ReportError

EXIT_OK, EXIT_USAGE = 0, 2


def add_report_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "report",
        description="Draw the picture of a job from its run folder: the mat from above with the station "
                    "footprints, every crossing coloured by outcome, the tour and the summary figures.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the job's run folder")
    p.add_argument("--out", type=Path, metavar="PNG", help=f"where to write it (default RUN_DIR/{REPORT_FILE})")
    p.set_defaults(handler=run_report)
    return p


def run_report(args: argparse.Namespace) -> int:
    run_dir: Path = args.run_dir
    if not run_dir.is_dir():
        print(f"rebar-cell report: error: {run_dir} is not a run folder", file=sys.stderr)
        return EXIT_USAGE
    try:
        out = render_report(run_dir, args.out or run_dir / REPORT_FILE)
    except (ReportError, OSError) as exc:
        print(f"rebar-cell report: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_USAGE
    print(out)
    return EXIT_OK
