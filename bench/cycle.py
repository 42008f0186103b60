"""Cycle time per tie in the simulated cell: the default tie motion against the same motion unblended.

Runs the whole default job twice in this process (each in a temporary run folder) and prints, for each,
the ties made, the simulated time per tie and ties per hour, and the ratio to the unblended run.

    python -m bench.cycle
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from rich.console import Console

from cell.compose import load_config, parse_config
from cell.config import CellConfig
from cell.job import start_job


def _run(config: CellConfig, folder: Path) -> tuple[int, float, float, float]:
    summary = start_job(config, folder, rrd_path=None, console=Console(quiet=True)).summary
    assert summary.cycle_time_per_tie_s is not None and summary.ties_per_hour is not None
    assert summary.sim_time_s is not None
    return summary.ties_done, summary.sim_time_s, summary.cycle_time_per_tie_s, summary.ties_per_hour


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blend-mm", type=float, default=load_config(None).motion.blend_mm)
    args = parser.parse_args()
    variants = [("stop at every waypoint", parse_config({"motion": {"blend_mm": 0.0}})),
                (f"blended travel ({args.blend_mm:g} mm)", parse_config({"motion": {"blend_mm": args.blend_mm}}))]
    rows = []
    with tempfile.TemporaryDirectory(prefix="rebar-bench-cycle-") as tmp:
        for i, (name, config) in enumerate(variants):
            rows.append((name, *_run(config, Path(tmp) / f"run{i}")))
    base = rows[0][3]
    print(f"{'tie motion':32s} {'ties':>5s} {'sim s':>8s} {'s/tie':>7s} {'ties/h':>8s} {'vs unblended':>13s}")
    for name, ties, sim_s, per_tie, per_hour in rows:
        print(f"{name:32s} {ties:5d} {sim_s:8.1f} {per_tie:7.3f} {per_hour:8.0f} {per_tie / base:13.3f}")


if __name__ == "__main__":
    main()
