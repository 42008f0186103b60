"""Cycle time and throughput of the simulated cell, timed on its honest clock, and where the time goes.

Runs whole jobs in this process (each in a temporary run folder): the default mat with the base fixed,
and mats larger than the arm reaches with the base moved by a person (3 m x 2 m, and 6 m x 2.4 m, the
base set by crane over the mat where its sides can't reach the middle) or driven along a rail beside a
6 m x 1 m strip; each at the default travel limits (250 mm/s, 1,200 mm/s^2) and at 500 mm/s. For each it
prints the ties made (of those the nose can tie), the simulated time, seconds per tie and ties per hour;
the job's time by part per tie; the planner's own estimate of the arm's moves beside the sim arm's
timing of the same moves; and the software's share of the cycle: the time it held the cell up, per tie
and as a fraction of the job (target 3 % or less).

    python -m bench.cycle              # every scenario
    python -m bench.cycle --only default
    python -m bench.cycle --speed 250  # the three manual mats and the rail at the default limits

The last table sets the scenarios side by side: ties per hour with and without the base's moves and
re-localisation, the relocation time, and the software's time on the clock per tie as a ratio to the
first scenario's, measured in the same process (the target: software per tie does not grow with the mat).
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console

from cell.compose import parse_config
from cell.job import start_job
from cell.summary import JobSummary

PARTS = (("capture", "survey: station moves, settling, frames"), ("detect", "detection on the clock"),
         ("move_base", "moving the base"), ("localize", "re-localising"), ("move", "hops and approaches"),
         ("touch_off", "touch-off descents"), ("tie", "gun cycle"), ("next_grid", "final retracts"),
         ("order", "ordering"))


@dataclass(frozen=True)
class Scenario:
    name: str
    config: dict[str, Any]


def scenarios(world: str) -> list[Scenario]:
    manual: dict[str, Any] = {"kind": "manual"}
    rail: dict[str, Any] = {"kind": "rail", "rail_start_mm": [0.0, -3500.0, 0.0], "rail_end_mm": [0.0, 3500.0, 0.0]}
    mats: tuple[tuple[str, dict[str, Any] | None, list[float] | None], ...] = (
        ("default", None, None), ("3x2 m manual", manual, [3000.0, 2000.0]),
        ("6x2.4 m manual", manual, [6000.0, 2400.0]), ("6x1 m rail", rail, [6000.0, 1000.0]))
    out = []
    for name, base, size in mats:
        for speed in (250.0, 500.0):
            merged: dict[str, Any] = {"sim": {"errors": world, **({"mat_size_mm": size} if size else {})},
                                      "motion": {"travel_speed_mm_s": speed}}
            if base is not None:
                merged["base"] = base
            out.append(Scenario(f"{name} @{speed:.0f}", merged))
    return out


def run(scenario: Scenario, folder: Path) -> JobSummary | None:
    """The scenario's job; None (and why, printed) when it could not start."""
    try:
        result = start_job(parse_config(scenario.config), folder, rrd_path=None, console=Console(quiet=True))
    except Exception as exc:  # a bench goes on to the next scenario, saying why this one could not run
        print(f"\n{scenario.name}: could not start: {type(exc).__name__}: {exc}")
        return None
    if result.fault:
        print(f"{scenario.name}: the job stopped: {result.fault}")
    return result.summary


def report(name: str, s: JobSummary) -> None:
    ties = max(s.ties_done, 1)
    sim = s.sim_time_s or 0.0
    print(f"\n{name}: {s.state}, {s.ties_done}/{s.crossings_true} ties, {s.placements} placement(s), "
          f"{s.stations} stations; {sim:.1f} s sim, {sim / ties:.3f} s/tie, {s.ties_per_hour or 0:.0f} ties/h; "
          f"tie error max {s.tie_error_mm_max or float('nan'):.2f} mm")
    spent = dict(s.time_by_state_s)
    spent["move"] = spent.get("move", 0.0) - s.touch_off_time_s
    spent["touch_off"] = s.touch_off_time_s
    for key, label in PARTS:
        if spent.get(key, 0.0) > 0.0005:
            print(f"  {label:42s} {spent[key] / ties:7.3f} s/tie  {spent[key]:8.1f} s")
    ratio = s.motion_measured_s / s.motion_planned_s if s.motion_planned_s else float("nan")
    print(f"  arm moves: planner's estimate {s.motion_planned_s:.1f} s, sim arm {s.motion_measured_s:.1f} s "
          f"(ratio {ratio:.3f})")
    share = s.software_on_clock_s / sim if sim else float("nan")
    print(f"  software on the clock: {1000 * s.software_on_clock_s / ties:.1f} ms/tie, {100 * share:.2f} % of the "
          f"job (all software, overlapped or not: {s.software_time_s:.1f} s)")


def compare(results: list[tuple[str, JobSummary]]) -> None:
    """The scenarios side by side; software per tie against the first one run."""
    if len(results) < 2:
        return
    print(f"\n{'scenario':24s} {'ties':>5s} {'ties/h':>7s} {'w/o base':>8s} {'relocation':>10s} "
          f"{'software':>9s} {'ratio':>6s}")
    base_ms = None
    for name, s in results:
        ties = max(s.ties_done, 1)
        sim = s.sim_time_s or 0.0
        working = sim - s.relocation_time_s
        ms = 1000.0 * s.software_on_clock_s / ties
        base_ms = base_ms or ms
        print(f"{name:24s} {s.ties_done:5d} {s.ties_per_hour or 0:7.0f} {3600.0 * s.ties_done / working:8.0f} "
              f"{s.relocation_time_s:9.1f}s {ms:6.1f} ms {ms / base_ms:6.2f}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--only", help="run the scenarios whose name starts with this (e.g. 'default')")
    parser.add_argument("--world", choices=("realistic", "ideal"), default="realistic",
                        help="the sim world's systematic errors (default: realistic)")
    parser.add_argument("--speed", type=float, choices=(250.0, 500.0), help="only the scenarios at this travel speed")
    args = parser.parse_args(argv)
    chosen = [s for s in scenarios(args.world) if (args.only is None or s.name.startswith(args.only))
              and (args.speed is None or s.name.endswith(f"@{args.speed:.0f}"))]
    results = []
    with tempfile.TemporaryDirectory(prefix="rebar-bench-cycle-") as tmp:
        for i, scenario in enumerate(chosen):
            summary = run(scenario, Path(tmp) / f"run{i}")
            if summary is not None:
                report(scenario.name, summary)
                results.append((scenario.name, summary))
    compare(results)


if __name__ == "__main__":
    main()
