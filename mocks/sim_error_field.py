"""How big one world's systematic errors are where the cell works: ``python -m mocks.sim_error_field``.

For each error seed it prints the arm's kinematic error field over the mat (the distance between where
the gun's TCP really is and where the arm's nominal model says it is, at tie poses over a grid covering
the mat, and at the camera's station height), the ToF depth error a flat target 700 mm straight ahead
reads, and the tools' offsets from their drawings. Frames: base; mm.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import apply, rotation_angle_deg
from mocks.arm_kinematics import CELL_REFERENCE_JOINTS_RAD, dh_fk, nominal_fk, nominal_ik_closest
from mocks.rig import SimRig
from mocks.sim_errors import SimErrors
from motion.poses import tool_down_pose

GRID_STEP_MM = 50.0
STATION_HEIGHT_MM = 700.0
"""Camera above the mat's top at a station (the default job's)."""


@dataclass(frozen=True)
class ErrorField:
    """TCP position error (true minus reported, mm) at each grid point (N, 3 base): vectors (N, 3) and their
    lengths (N,)."""

    points_mm: NDArray[np.float64]
    vectors_mm: NDArray[np.float64]

    @property
    def errors_mm(self) -> NDArray[np.float64]:
        return np.asarray(np.linalg.norm(self.vectors_mm, axis=1))

    @property
    def varying_max_mm(self) -> float:
        """The largest departure from the field's mean vector: the part no single rigid shift removes."""
        return float(np.max(np.linalg.norm(self.vectors_mm - self.vectors_mm.mean(axis=0), axis=1)))

    @property
    def mean_mm(self) -> float:
        return float(np.mean(self.errors_mm))

    @property
    def max_mm(self) -> float:
        return float(np.max(self.errors_mm))


def mat_grid(rig: SimRig, height_above_top_mm: float = 0.0, step_mm: float = GRID_STEP_MM) -> NDArray[np.float64]:
    """(N, 3) base points on a grid over the top mat's outline, ``height_above_top_mm`` above its tie height."""
    s = rig.mat_spec
    mat = rig.build_mat()
    xs = np.arange(0.0, s.length_x_mm + 1e-9, step_mm)
    ys = np.arange(0.0, s.width_y_mm + 1e-9, step_mm)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, mat.tie_height_mm + height_above_top_mm)])
    return apply(rig.T_base_mat, pts)


def kinematic_error_field(rig: SimRig, T_flange_tool: NDArray[np.float64], points_mm: NDArray[np.float64],
                          yaw_rad: float) -> ErrorField:
    """|true - nominal| of the tool point, for tool-down poses at ``points_mm`` (unreachable ones skipped)."""
    true_dh = rig.true_dh
    q = np.asarray(CELL_REFERENCE_JOINTS_RAD, dtype=float)
    kept, errs = [], []
    for p in points_mm:
        T_flange = tool_down_pose(p, yaw_rad) @ np.linalg.inv(T_flange_tool)
        sol = nominal_ik_closest(T_flange, q)
        if sol is None:
            continue
        reported = nominal_fk(sol) @ T_flange_tool
        true = dh_fk(true_dh, sol) @ T_flange_tool
        kept.append(p)
        errs.append(true[:3, 3] - reported[:3, 3])
    return ErrorField(np.array(kept).reshape(-1, 3), np.array(errs).reshape(-1, 3))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, default=5, help="error seeds 0..N-1")
    args = parser.parse_args(argv)
    yaw = float(np.arctan2(SimRig().T_base_mat[1, 0], SimRig().T_base_mat[0, 0]))
    rows = []
    for seed in range(args.seeds):
        rig = SimRig(errors=SimErrors.realistic(seed))
        e = rig.errors
        tie = kinematic_error_field(rig, rig.T_flange_gun, mat_grid(rig), yaw)
        station = kinematic_error_field(rig, rig.T_flange_camera, mat_grid(rig, STATION_HEIGHT_MM), yaw)
        depth700 = float(e.depth.range_error_mm(700.0))
        gun = rig.T_flange_gun_drawing[:3, 3] - rig.T_flange_gun[:3, 3]
        gun_deg = rotation_angle_deg(rig.T_flange_gun_drawing[:3, :3], rig.T_flange_gun[:3, :3])
        probe = float(np.linalg.norm(rig.T_flange_probe_drawing[:3, 3] - rig.T_flange_probe[:3, 3]))
        rows.append((tie.mean_mm, tie.max_mm, station.mean_mm, station.max_mm, depth700))
        print(f"seed {seed}: TCP error at tie poses mean {tie.mean_mm:.3f} / max {tie.max_mm:.3f} mm "
              f"(varying part up to {tie.varying_max_mm:.3f} mm; {len(tie.errors_mm)} pts), "
              f"at stations mean {station.mean_mm:.3f} / max {station.max_mm:.3f} mm; "
              f"depth at 700 mm {depth700:+.2f} mm (offset {e.depth.offset_mm:+.2f} mm, scale "
              f"{100 * e.depth.scale:+.3f} %, wiggle {e.depth.wiggle_amplitude_mm:.2f} mm / "
              f"{e.depth.wiggle_period_mm:.0f} mm); gun TCP {np.linalg.norm(gun):.2f} mm / {gun_deg:.2f}°, "
              f"probe {probe:.3f} mm; board scale {100 * e.board_scale:+.3f} %, bow {e.board_bow_mm:+.2f} mm")
    a = np.array(rows)
    print(f"over {args.seeds} seeds: TCP error at tie poses mean {a[:, 0].mean():.3f} mm (seed means "
          f"{a[:, 0].min():.3f}..{a[:, 0].max():.3f}), max {a[:, 1].max():.3f} mm; |depth error at 700 mm| "
          f"mean {np.abs(a[:, 4]).mean():.2f} mm, max {np.abs(a[:, 4]).max():.2f} mm")


if __name__ == "__main__":
    main()
