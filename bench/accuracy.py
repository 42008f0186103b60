"""Tie accuracy end to end on realistic simulated worlds: the calibration wizard, then a job, per world.

For each error seed (one physical cell's systematic errors: ToF depth offset, scale and wiggle, RGB-ToF
registration, arm kinematics, tool offsets, board print; ``mocks.sim_errors``) it runs the sim wizard
exactly as ``rebar-cell calibrate --sim`` does, then the default job with the file it saved, and prints
what the calibration left (depth offset and scale, hand-eye, gun TCP, against the world's truth) and the
job's tie error (mean / p95 / max, every tie fired scored) with its ties off their crossing. Then, on the
first ``--ablate`` worlds, the same job without one part of the chain each: no depth correction (the
touch-off then finds the bars off their predicted height and stops the job: the reason is printed), the
gun TCP from its drawing instead of measured, no touch-off, and neither depth correction nor touch-off.

Targets over 20 worlds: every tie on its crossing and within 2.0 mm, p95 <= 1.0 mm, depth left <= 0.5 mm
and <= 0.1 %, gun TCP <= 0.5 mm.

    python -m bench.accuracy --seeds 20            # about 3 minutes a world on these machines
    python -m bench.accuracy --seeds 3 --ablate 1
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from calibration.calibration_file import load_calibration, save_calibration
from cell.calibrate_command import calibrate_cell
from cell.compose import parse_config
from cell.job import start_job
from cell.summary import JobSummary
from cell.wizard_ui import ConsoleUI
from mocks.cell_plugin import SimWorldSettings
from mocks.sim_cell import WORLD_STATE_FILE


@dataclass(frozen=True)
class JobFigures:
    ties: int
    off_crossing: int
    mean_mm: float
    p95_mm: float
    max_mm: float
    state: str
    fault: str | None = None
    errors_mm: tuple[float, ...] = ()
    """Every tie's error, from the sim world's record (the bench may read the truth; the product never)."""

    @classmethod
    def of(cls, s: JobSummary, fault: str | None = None, errors_mm: tuple[float, ...] = ()) -> JobFigures:
        nan = float("nan")
        return cls(s.ties_done, s.ties_off_crossing or 0, s.tie_error_mm_mean or nan, s.tie_error_mm_p95 or nan,
                   s.tie_error_mm_max or nan, s.state, fault, errors_mm)

    def text(self) -> str:
        why = f": {self.fault}" if self.fault else ""
        return (f"{self.ties:3d} tied, {self.off_crossing} off, {self.mean_mm:5.2f} / {self.p95_mm:5.2f} / "
                f"{self.max_mm:5.2f} mm ({self.state}{why})")


def world_config(seed: int, calibration: Path | None = None, touch_off: bool = True) -> dict[str, Any]:
    config: dict[str, Any] = {"sim": {"errors": "realistic", "error_seed": seed}, "motion": {"touch_off": touch_off}}
    if calibration is not None:
        config["calibration"] = {"path": str(calibration)}
    return config


def calibrate(seed: int, out: Path) -> dict[str, Any]:
    """The wizard on world ``seed`` (unattended, as ``calibrate --sim``); its metrics, scored vs truth."""
    metrics = out.with_suffix(".metrics.json")
    ui = ConsoleUI(Console(quiet=True), None, interactive=False)
    calibrate_cell(parse_config(world_config(seed)), ui, sim=True, seed=0, out=out, initial_path=None,
                   json_path=metrics)
    data: dict[str, Any] = json.loads(metrics.read_text())
    return data


def job(config: dict[str, Any], folder: Path, accept_unvalidated: bool = False) -> JobFigures:
    result = start_job(parse_config(config), folder, rrd_path=None, console=Console(quiet=True),
                       status=Console(quiet=True), accept_unvalidated=accept_unvalidated)
    return JobFigures.of(result.summary, result.fault, _tie_errors(folder / WORLD_STATE_FILE))


def _tie_errors(world_state: Path) -> tuple[float, ...]:
    if not world_state.exists():
        return ()
    ties = json.loads(world_state.read_text())["ties"]
    return tuple(float(t["error_mm"]) for t in ties if t["error_mm"] is not None)


def ablations(seed: int, calibration: Path, folder: Path) -> dict[str, JobFigures]:
    """The job with one part of the chain taken out at a time."""
    cal = load_calibration(calibration)
    drawing = SimWorldSettings(errors="realistic", error_seed=seed).rig().T_flange_gun_drawing
    variants = {"no depth correction": replace(cal, depth_model=None),
                "gun TCP from its drawing": replace(cal, T_flange_gun=np.asarray(drawing, dtype=float))}
    out = {}
    for name, variant in variants.items():
        path = folder / f"{name.replace(' ', '_')}.json"
        save_calibration(path, variant, keep_previous=False)
        out[name] = job(world_config(seed, path), folder / f"run-{path.stem}")
    out["no touch-off"] = job(world_config(seed, calibration, touch_off=False), folder / "run-no-touch-off")
    # Without its depth correction the touch-off catches the error and stops the job; without both, it ties.
    no_depth = folder / "no_depth_correction.json"
    out["no depth, no touch-off"] = job(world_config(seed, no_depth, touch_off=False), folder / "run-no-depth-no-touch")
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, default=20, help="worlds 0..N-1 (default 20)")
    parser.add_argument("--ablate", type=int, default=5, help="run the ablations on the first N worlds (default 5)")
    args = parser.parse_args(argv)
    rows: list[tuple[int, dict[str, Any], JobFigures]] = []
    ablated: dict[str, list[JobFigures]] = {}
    with tempfile.TemporaryDirectory(prefix="rebar-bench-accuracy-") as tmp:
        for seed in range(args.seeds):
            folder = Path(tmp) / f"world{seed}"
            folder.mkdir()
            calibration = folder / "calibration.json"
            metrics = calibrate(seed, calibration)
            if not calibration.exists():
                failed = [c["name"] for c in metrics.get("checks", []) if not c.get("passed")]
                print(f"world {seed:2d}: the wizard saved no calibration (failed: {', '.join(failed)})", flush=True)
                continue
            figures = job(world_config(seed, calibration), folder / "run")
            rows.append((seed, metrics, figures))
            print(f"world {seed:2d}: {_calibration_text(metrics)} | job {figures.text()}", flush=True)
            if seed < args.ablate:
                for name, result in ablations(seed, calibration, folder).items():
                    ablated.setdefault(name, []).append(result)
                    print(f"          {name:26s} {result.text()}", flush=True)
    _print_totals(rows, ablated, args.seeds)


def _calibration_text(m: dict[str, Any]) -> str:
    d, g, he = m["depth"], m["gun_tcp"], m["hand_eye"]
    return (f"depth left {d['offset_error_mm']:+.2f} mm {d['scale_error_pct']:+.3f} %, hand-eye "
            f"{he['translation_error_mm']:.2f} mm {he['rotation_error_deg']:.3f}°, gun TCP {g['error_mm']:.2f} mm")


def _print_totals(rows: list[tuple[int, dict[str, Any], JobFigures]], ablated: dict[str, list[JobFigures]],
                  seeds: int) -> None:
    if not rows:
        print("no world calibrated")
        return
    figures = [f for _, _, f in rows]
    depth_mm = max(abs(m["depth"]["offset_error_mm"]) for _, m, _ in rows)
    depth_pct = max(abs(m["depth"]["scale_error_pct"]) for _, m, _ in rows)
    gun = max(m["gun_tcp"]["error_mm"] for _, m, _ in rows)
    print(f"\nover {len(rows)} of {seeds} worlds calibrated:")
    print(f"  depth left, worst: {depth_mm:.2f} mm (target <= 0.5), {depth_pct:.3f} % (target <= 0.1)")
    print(f"  gun TCP, worst: {gun:.2f} mm (target <= 0.5)")
    print(f"  ties off their crossing: {sum(f.off_crossing for f in figures)} (target 0); jobs not done: "
          f"{sum(f.state != 'done' for f in figures)}")
    print(f"  tie error: worst mean {max(f.mean_mm for f in figures):.2f} mm, worst p95 "
          f"{max(f.p95_mm for f in figures):.2f} mm (target <= 1.0), worst max {max(f.max_mm for f in figures):.2f} "
          "mm (target <= 2.0)")
    pooled = np.concatenate([np.asarray(f.errors_mm, dtype=float) for f in figures])
    if len(pooled):
        print(f"  tie error over all {len(pooled)} ties: mean {pooled.mean():.2f} mm, p95 "
              f"{np.percentile(pooled, 95):.2f} mm (target <= 1.0), max {pooled.max():.2f} mm")
    if ablated:
        print("\nablation (worst over the ablated worlds): ties off / error mean / p95 / max")
        print(f"  {'full chain':26s} {_worst(figures[:len(next(iter(ablated.values())))])}")
        for name, results in ablated.items():
            print(f"  {name:26s} {_worst(results)}")


def _worst(results: list[JobFigures]) -> str:
    return (f"{sum(r.off_crossing for r in results):3d} off, {max(r.mean_mm for r in results):5.2f} / "
            f"{max(r.p95_mm for r in results):5.2f} / {max(r.max_mm for r in results):5.2f} mm")


if __name__ == "__main__":
    main()
