"""Random rebar scenes and the on-demand datasets the vision benchmarks read.

``random_scene`` draws one mat (bar diameters, unequal spacings, jitter, missing bars, bottom-mat drop,
clutter) and one camera (height above the top mat, tilt, yaw over the mat, resolution, lens
distortion, sensor artefacts). Two suites: ``standard`` (an indoor ToF over a tidy mat) and ``hard``
(sun, strong noise, drop-out patches, more clutter and tilt, extreme bar sizes, missing bars).

Run ``python -m mocks.scenes --suite standard|hard --out DIR [--count N] [--seed S]`` to write a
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

SUITES = ("standard", "hard")
DEFAULT_COUNT = 80
"""Scenes per suite by default. With seed 0 this gives 1959 visible crossings (standard) and 1422
(hard): the hard suite's missing bars, thick bars and clutter leave about 18 per scene against 24."""
INDEX_FILE = "index.json"


@dataclass(frozen=True)
class SuiteRanges:
    """The distributions one suite draws from (mm, degrees, fractions)."""

    diameters_mm: tuple[float, ...]
    jitter_mm: tuple[float, float]
    angle_jitter_deg: tuple[float, float]
    missing: tuple[float, float]
    clutter: tuple[int, int]
    tilt_deg: tuple[float, float]
    artefacts: ToFArtefacts


SUITE_RANGES = {
    "standard": SuiteRanges((12.0, 14.0, 16.0, 20.0, 25.0), (1.0, 3.0), (0.1, 0.6), (0.0, 0.04), (0, 2),
                            (0.0, 8.0), ToFArtefacts.standard()),
    "hard": SuiteRanges((10.0, 12.0, 25.0, 28.0, 32.0), (2.5, 6.0), (0.4, 1.5), (0.05, 0.2), (2, 5),
                        (4.0, 12.0), ToFArtefacts.hard()),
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
    height = rng.uniform(500.0, 1100.0)
    tilt = np.radians(rng.uniform(*ranges.tilt_deg))
    half_diag = np.arctan(max_field_radius(intr))
    reach = height * np.tan(min(half_diag + tilt, np.radians(75.0)))
    side = 2 * reach * rng.uniform(1.0, 1.3)
    spec = MatSpec(
        length_x_mm=float(side * rng.uniform(1.0, 1.2)),
        width_y_mm=float(side * rng.uniform(0.9, 1.1)),
        upper_diameter_mm=float(rng.choice(ranges.diameters_mm)),
        lower_diameter_mm=float(rng.choice(ranges.diameters_mm)),
        upper_spacing_mm=float(rng.uniform(100.0, 300.0)),
        lower_spacing_mm=float(rng.uniform(100.0, 300.0)),
        bottom_diameter_mm=float(rng.choice((10.0, 12.0, 16.0))),
        bottom_spacing_mm=float(rng.uniform(150.0, 300.0)),
        bottom_drop_mm=float(rng.uniform(150.0, 260.0)),
        position_jitter_mm=float(rng.uniform(*ranges.jitter_mm)),
        angle_jitter_deg=float(rng.uniform(*ranges.angle_jitter_deg)),
        missing_bar_fraction=float(rng.uniform(*ranges.missing)),
        clutter_count=int(rng.integers(ranges.clutter[0], ranges.clutter[1] + 1)),
        seed=int(rng.integers(2**31)),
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
        view = render_mat(mat, T_base_camera, intr, artefacts, rng)
        truth = {**view.truth, "suite": suite, "scene": i, "dataset_seed": seed}
        capture = Capture(rgb=view.rgb, depth=view.depth, intrinsics=intr, serial=SimRig().camera_serial,
                          timestamp_s=float(i), T_base_camera=T_base_camera,
                          T_base_flange=T_base_camera @ T_camera_flange)
        name = f"{suite}_{i:04d}"
        paths.append(write_capture(out / name, capture, sidecars={TRUTH_FILE: truth}))
        entries.append({"path": name, "crossings": len(truth["crossings"]),
                        "occluded_crossings": truth["occluded_crossings"], "width": intr.width,
                        "height": intr.height, "hard": truth["hard"]})
    index = {"suite": suite, "seed": seed, "count": count,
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
