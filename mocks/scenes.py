"""Random rebar scenes and the on-demand datasets the vision benchmarks read.

``random_scene`` draws one mat (bar diameters, unequal spacings, skew, jitter, missing bars, bottom-mat
drop, clutter) and one camera (height above the top mat, tilt, yaw over the mat, resolution, lens
distortion, sensor artefacts); ``random_tied`` picks which of its crossings already carry a tie (a
share drawn per scene), whose wire the renderer draws. Three suites:

- ``standard``: an indoor ToF over a tidy mat;
- ``hard``: sun, strong noise, drop-out patches, more clutter and tilt, extreme bar sizes, missing bars;
- ``wide``: the physical range the default detector is written for (docs/vision.md), with standard ToF
  artefacts: EN 10080 / BS 4449 and ASTM A615 bar sizes from 6 to 57 mm drawn per family (so the two
  bars of a crossing may differ by any ratio in that range), spacings 50-400 mm (never under the
  clear spacing of max(25 mm, one diameter)), bars crossing at 60-120 degrees, camera heights
  400-1,500 mm above the top mat, tilt up to 15 degrees, clutter from a few mm (a glove, a coil of tie
  wire) to a few hundred mm tall.

Run ``python -m mocks.scenes --suite standard|hard|wide --out DIR [--count N] [--seed S]`` to write a
dataset: one capture folder per scene (``vision.capture`` format, with ``truth.json``) and an
``index.json``. Datasets are generated, never committed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.transforms import invert, make_transform, rot_z
from mocks.mat import Mat, MatSpec, build_mat
from mocks.render_rays import max_field_radius
from mocks.renderer import render_mat
from mocks.rig import SimRig
from mocks.tof_artefacts import ToFArtefacts
from vision.capture import CameraIntrinsics, Capture, write_capture
from vision.scoring import TRUTH_FILE

SUITES = ("standard", "hard", "wide")
DEFAULT_COUNT = 80
"""Scenes per suite by default (enough for over a thousand visible crossings in each suite)."""
INDEX_FILE = "index.json"
GENERATOR_VERSION = 2
"""Bumped whenever the same seed would render different scenes; caches of datasets key on it.
(2: tie wire at tied crossings, skewed and site-range mats.)"""

EN_10080_DIAMETERS_MM = (6.0, 8.0, 10.0, 12.0, 16.0, 20.0, 25.0, 32.0, 40.0)
"""Preferred nominal sizes of EN 10080 / BS 4449 ribbed bars."""
ASTM_A615_DIAMETERS_MM = (9.5, 12.7, 15.9, 19.1, 22.2, 25.4, 28.7, 32.3, 35.8, 43.0, 57.3)
"""ASTM A615 bar designations #3-#11, #14 and #18 (nominal diameters, mm)."""
MIN_RANGE_MM = 250.0
"""Nearest clutter's top may come to the camera: the OAK ToF's 0.2 m minimum range, with a margin."""
MIN_BAR_PX = 3.0
"""Thinnest a bar may look in a wide-suite frame: a station is planned low enough for that (a 6 mm bar
at 1.5 m is 1.8 px on a 640-px-wide 70-degree sensor, below what any depth camera resolves)."""


@dataclass(frozen=True)
class SuiteRanges:
    """The distributions one suite draws from (mm, degrees, fractions). Pairs are (low, high).

    ``skew_deg``: the largest turn of the lower bars from square (either way). ``clutter_height_mm``:
    None for the planks and boxes of the standard and hard suites, else the heights of site clutter
    (see ``mocks.mat.MatSpec``). ``spacing_log``: spacings drawn log-uniformly rather than uniformly.
    ``tied_share``: the share of a scene's crossings already tied is drawn uniformly in this range.
    ``min_bar_px``: when positive, a camera height at which the thinnest bar would look narrower than
    this (px) is redrawn below the height where it doesn't.
    """

    diameters_mm: tuple[float, ...]
    jitter_mm: tuple[float, float]
    angle_jitter_deg: tuple[float, float]
    missing: tuple[float, float]
    clutter: tuple[int, int]
    tilt_deg: tuple[float, float]
    artefacts: ToFArtefacts
    height_mm: tuple[float, float] = (500.0, 1100.0)
    spacing_mm: tuple[float, float] = (100.0, 300.0)
    spacing_log: bool = False
    skew_deg: float = 0.0
    clutter_height_mm: tuple[float, float] | None = None
    tied_share: tuple[float, float] = (0.0, 1.0)
    min_bar_px: float = 0.0


SUITE_RANGES = {
    "standard": SuiteRanges((12.0, 14.0, 16.0, 20.0, 25.0), (1.0, 3.0), (0.1, 0.6), (0.0, 0.04), (0, 2),
                            (0.0, 8.0), ToFArtefacts.standard()),
    "hard": SuiteRanges((10.0, 12.0, 25.0, 28.0, 32.0), (2.5, 6.0), (0.4, 1.5), (0.05, 0.2), (2, 5),
                        (4.0, 12.0), ToFArtefacts.hard()),
    "wide": SuiteRanges(tuple(sorted(EN_10080_DIAMETERS_MM + ASTM_A615_DIAMETERS_MM)), (1.0, 4.0), (0.1, 1.0),
                        (0.0, 0.05), (0, 4), (0.0, 15.0), ToFArtefacts.standard(), height_mm=(400.0, 1500.0),
                        spacing_mm=(50.0, 400.0), spacing_log=True, skew_deg=30.0, clutter_height_mm=(3.0, 400.0),
                        min_bar_px=MIN_BAR_PX),
}


def suite_ranges(suite: str) -> SuiteRanges:
    """The ranges of ``suite``.

    Raises:
        ValueError: ``suite`` is not one of SUITES.
    """
    if suite not in SUITE_RANGES:
        raise ValueError(f"unknown scene suite {suite!r}; choose one of: {', '.join(SUITES)}")
    return SUITE_RANGES[suite]


def random_intrinsics(rng: np.random.Generator) -> CameraIntrinsics:
    """1280x720 or 640x480, 60-76 degree horizontal field, mild barrel or pincushion distortion.

    Redraws until the distortion stays monotonic a quarter beyond the image corners, so every pixel
    has exactly one ray (as with a real, calibrated lens).
    """
    while True:
        width, height = ((1280, 720), (640, 480))[int(rng.integers(2))]
        hfov = np.radians(rng.uniform(60.0, 76.0))
        fx = (width / 2) / np.tan(hfov / 2)
        k1 = rng.uniform(-0.12, 0.08)
        dist = (k1, rng.uniform(-0.04, 0.06), rng.uniform(-8e-4, 8e-4), rng.uniform(-8e-4, 8e-4),
                rng.uniform(-0.015, 0.015))
        intr = CameraIntrinsics(width, height, float(fx), float(fx * rng.uniform(0.997, 1.003)),
                                width / 2 + rng.uniform(-0.01, 0.01) * width,
                                height / 2 + rng.uniform(-0.01, 0.01) * height, tuple(float(d) for d in dist))
        corner = np.hypot(width / 2, height / 2) / fx * 1.3
        r = np.linspace(0.0, corner, 200)
        radial = r * (1 + dist[0] * r**2 + dist[1] * r**4 + dist[4] * r**6)
        if np.all(np.diff(radial) > 0):
            return intr


def random_scene(rng: np.random.Generator, suite: str) -> tuple[Mat, NDArray[np.float64], CameraIntrinsics,
                                                                ToFArtefacts]:
    """Draw one scene of ``suite``: (mat with its T_base_mat, T_base_camera, intrinsics, artefacts).

    Raises:
        ValueError: unknown suite.
    """
    ranges = suite_ranges(suite)
    intr = random_intrinsics(rng)
    height = rng.uniform(*ranges.height_mm)
    tilt = np.radians(rng.uniform(*ranges.tilt_deg))
    half_diag = np.arctan(max_field_radius(intr))
    reach = height * np.tan(min(half_diag + tilt, np.radians(75.0)))
    side = 2 * reach * rng.uniform(1.0, 1.3)
    length_x, width_y = float(side * rng.uniform(1.0, 1.2)), float(side * rng.uniform(0.9, 1.1))
    upper_d, lower_d = float(rng.choice(ranges.diameters_mm)), float(rng.choice(ranges.diameters_mm))
    spacings = [_spacing(rng, ranges) for _ in range(2)]
    skew = float(rng.uniform(-ranges.skew_deg, ranges.skew_deg)) if ranges.skew_deg else 0.0
    if ranges.min_bar_px > 0:
        # A station is planned low enough to resolve the thinnest bar.
        highest = min(upper_d, lower_d) * min(intr.fx, intr.fy) / ranges.min_bar_px
        if height > highest:
            height = float(rng.uniform(ranges.height_mm[0], max(highest, ranges.height_mm[0])))
    # Bars of one layer are never closer than the clear spacing max(25 mm, one diameter) allows.
    spacings = [max(sp, d + max(25.0, d)) for sp, d in zip(spacings, (upper_d, lower_d), strict=True)]
    clutter_heights = None
    if ranges.clutter_height_mm is not None:
        clutter_heights = (ranges.clutter_height_mm[0],
                           max(ranges.clutter_height_mm[0], min(ranges.clutter_height_mm[1], height - MIN_RANGE_MM)))
    spec = MatSpec(
        length_x_mm=length_x,
        width_y_mm=width_y,
        upper_diameter_mm=upper_d,
        lower_diameter_mm=lower_d,
        upper_spacing_mm=spacings[0],
        lower_spacing_mm=spacings[1],
        bottom_diameter_mm=float(rng.choice((10.0, 12.0, 16.0))),
        bottom_spacing_mm=float(rng.uniform(150.0, 300.0)),
        bottom_drop_mm=float(rng.uniform(150.0, 260.0)),
        position_jitter_mm=float(rng.uniform(*ranges.jitter_mm)),
        angle_jitter_deg=float(rng.uniform(*ranges.angle_jitter_deg)),
        missing_bar_fraction=float(rng.uniform(*ranges.missing)),
        clutter_count=int(rng.integers(ranges.clutter[0], ranges.clutter[1] + 1)),
        seed=int(rng.integers(2**31)),
        skew_deg=skew,
        clutter_height_mm=clutter_heights,
    )
    T_base_mat = make_transform(rot_z(rng.uniform(-np.pi, np.pi)),
                                [rng.uniform(500, 1000), rng.uniform(-400, 400), rng.uniform(-700, -500)])
    mat = build_mat(spec, T_base_mat)
    # Looking straight down (camera z = mat -z), yawed at random, then tilted about a random horizontal axis.
    down = rot_z(rng.uniform(0.0, 2 * np.pi)) @ np.diag([1.0, -1.0, -1.0])
    axis_angle = rng.uniform(0.0, 2 * np.pi)
    tilt_R = Rotation.from_rotvec(tilt * np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])).as_matrix()
    centre = np.array([spec.length_x_mm, spec.width_y_mm]) * (0.5 + rng.uniform(-0.12, 0.12, 2))
    T_mat_camera = make_transform(tilt_R @ down, [centre[0], centre[1], mat.tie_height_mm + height])
    return mat, T_base_mat @ T_mat_camera, intr, ranges.artefacts


def _spacing(rng: np.random.Generator, ranges: SuiteRanges) -> float:
    lo, hi = ranges.spacing_mm
    if ranges.spacing_log:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    return float(rng.uniform(lo, hi))


def random_tied(rng: np.random.Generator, mat: Mat, suite: str) -> tuple[int, ...]:
    """Indices of the crossings of ``mat`` that already carry a tie: each one with a probability (the
    share) drawn per scene from the suite's ``tied_share``.

    Raises:
        ValueError: unknown suite.
    """
    share = rng.uniform(*suite_ranges(suite).tied_share)
    return tuple(int(i) for i in np.flatnonzero(rng.random(len(mat.crossings)) < share))


def generate_suite(suite: str, out_dir: str | Path, count: int = DEFAULT_COUNT, seed: int = 0) -> list[Path]:
    """Write ``count`` scenes of ``suite`` as capture folders under ``out_dir``, plus ``index.json``.

    Scene i is drawn from its own generator seeded by (seed, suite, i), so any one scene can be
    regenerated alone. ``T_base_flange`` is set from the sim rig's true hand-eye.

    Raises:
        ValueError: unknown suite or count < 1.
        FileExistsError: ``out_dir`` exists and is not empty (datasets are never overwritten).
    """
    suite_ranges(suite)
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: output folder exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    T_camera_flange = invert(SimRig().T_flange_camera)
    paths: list[Path] = []
    entries: list[dict[str, Any]] = []
    started = time.perf_counter()
    for i in range(count):
        rng = np.random.default_rng([seed, SUITES.index(suite), i])
        mat, T_base_camera, intr, artefacts = random_scene(rng, suite)
        # Ties from a generator of their own: the same scene with or without ties is the same scene.
        tied = random_tied(np.random.default_rng([seed, SUITES.index(suite), i, 1]), mat, suite)
        view = render_mat(mat, T_base_camera, intr, artefacts, rng, tied=tied)
        truth = {**view.truth, "suite": suite, "scene": i, "dataset_seed": seed}
        capture = Capture(rgb=view.rgb, depth=view.depth, intrinsics=intr, serial=SimRig().camera_serial,
                          timestamp_s=float(i), T_base_camera=T_base_camera,
                          T_base_flange=T_base_camera @ T_camera_flange)
        name = f"{suite}_{i:04d}"
        paths.append(write_capture(out / name, capture, sidecars={TRUTH_FILE: truth}))
        entries.append({"path": name, "crossings": len(truth["crossings"]),
                        "tied_crossings": sum(bool(c["tied"]) for c in truth["crossings"]),
                        "occluded_crossings": truth["occluded_crossings"], "width": intr.width,
                        "height": intr.height, "hard": truth["hard"],
                        "camera_height_mm": round(truth["camera_height_mm"], 1)})
    index = {"suite": suite, "seed": seed, "count": count, "generator_version": GENERATOR_VERSION,
             "total_crossings": sum(e["crossings"] for e in entries),
             "generation_s": round(time.perf_counter() - started, 2), "scenes": entries}
    (out / INDEX_FILE).write_text(json.dumps(index, indent=1))
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mocks.scenes", description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", required=True, choices=SUITES)
    parser.add_argument("--out", required=True, type=Path, help="output folder (must be new or empty)")
    parser.add_argument("--count", type=int, default=DEFAULT_COUNT, help=f"scenes (default {DEFAULT_COUNT})")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        paths = generate_suite(args.suite, args.out, args.count, args.seed)
    except (ValueError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    index = json.loads((args.out / INDEX_FILE).read_text())
    elapsed = time.perf_counter() - started
    print(f"{len(paths)} {args.suite} scenes, {index['total_crossings']} visible crossings, "
          f"written to {args.out} in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
