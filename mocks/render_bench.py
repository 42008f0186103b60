"""Render-time benchmark: ``python -m mocks.render_bench [--repeats N] [--profile]``.

Renders the same standard-suite scenes at 1280x720 and 640x480 and prints the median wall and CPU
time per frame (after one warm-up render per size, which builds the textures and the ray grid; those
are cached). It also renders the rig's own default camera over the default-size mat. Single-threaded
BLAS is forced so the figure is for one core.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import cProfile
import pstats
import statistics
import time

import cv2
import numpy as np

from mocks.renderer import render_mat
from mocks.rig import default_intrinsics
from mocks.scenes import random_scene
from mocks.tof_artefacts import ToFArtefacts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mocks.render_bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="print the top functions of one 1280x720 render")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(2026)
    scenes = [random_scene(rng, "standard")[:2] for _ in range(args.scenes)]
    art = ToFArtefacts.standard()
    for width, height in ((1280, 720), (640, 480)):
        intr = default_intrinsics(width, height)
        render_mat(scenes[0][0], scenes[0][1], intr, art, rng)  # warm-up: textures, ray grid
        walls, cpus = [], []
        for mat, T_base_camera in scenes:
            for _ in range(args.repeats):
                w0, c0 = time.perf_counter(), time.process_time()
                render_mat(mat, T_base_camera, intr, art, rng)
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
        print(f"{width}x{height}: median {statistics.median(walls) * 1000:.0f} ms wall, "
              f"{statistics.median(cpus) * 1000:.0f} ms CPU per frame (min {min(walls) * 1000:.0f} ms, "
              f"{len(walls)} renders of {len(scenes)} scenes)")
    if args.profile:
        intr = default_intrinsics()
        mat, T_base_camera = scenes[0]
        prof = cProfile.Profile()
        prof.runcall(render_mat, mat, T_base_camera, intr, art, rng)
        pstats.Stats(prof).sort_stats("cumtime").print_stats(18)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
