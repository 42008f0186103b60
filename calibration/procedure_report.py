"""What a calibration procedure reports: its metrics (what it measured itself, no ground truth) and its
gates (each figure against its limit, ``calibration.gates``), for what has been run so far.

Kept apart from ``calibration.procedure``'s orchestration. Units: mm, px, degrees in reports.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from calibration.gates import CheckResult

if TYPE_CHECKING:
    from calibration.procedure import CalibrationProcedure


def procedure_metrics(self: CalibrationProcedure) -> dict[str, Any]:
    """The metrics dict (JSON-serialisable): what the procedure itself measured, no ground truth."""
    out: dict[str, Any] = {}
    if self.intrinsics is not None:
        r = self.intrinsics
        m: dict[str, Any] = {"rms_px": r.rms_px, "mean_abs_error_px": list(r.mean_abs_error_px),
                             "views": len(r.views), "rejected_views": [v.index for v in r.rejected],
                             "coefficients": {k: list(v) for k, v in r.coefficients.items()}}
        out["intrinsics"] = m
    if self.frame_alignment is not None:
        fa = self.frame_alignment
        m = {"touches": int(fa.residuals_mm.size), "rms_mm": fa.rms_mm, "loo_rms_mm": fa.loo_rms_mm,
             "loo_residuals_mm": fa.loo_residuals_mm.tolist(), "limit_mm": fa.flags.limit_mm,
             "flagged": [i + 1 for i in fa.flags.flagged],
             "scale": fa.scale, "scale_std": fa.scale_std, "scale_suspect": fa.scale_suspect,
             "message": fa.message, "board_scale_used": self.board_scale,
             "board_scale_touch": self.board_scale_touch, "board_scale_hand_eye": self.board_scale_hand_eye}
        out["frame_alignment"] = m
    if self.hand_eye is not None:
        he = self.hand_eye
        m = {"method": he.method, "disagreement_mm": he.disagreement_mm, "disagreement_deg": he.disagreement_deg,
             "board_scatter_mm": he.board_scatter_mm, "board_scatter_deg": he.board_scatter_deg,
             "reprojection_rms_px": he.reprojection_rms_px, "warnings": list(he.warnings)}
        if he.rotation_spread is not None:
            m["rotation_spread_deg"] = he.rotation_spread.max_pair_deg
        out["hand_eye"] = m
    if self.depth is not None:
        out["depth"] = self.depth.as_dict()
    if self.gun_tcp is not None:
        out["gun_tcp"] = {**self.gun_tcp.as_dict(),
                          "change_from_drawing_mm": float(np.linalg.norm(
                              self.gun_tcp.t_flange_mm - np.asarray(self.T_flange_gun, float)[:3, 3]))}
    if self.displacement is not None or self.probe is not None:
        out["validation"] = {
            "displacement": self.displacement.as_dict() if self.displacement else None,
            "probe": self.probe.as_dict() if self.probe else None,
            "probe_depth": self.probe_depth.as_dict() if self.probe_depth else None,
        }
    return out


def procedure_checks(self: CalibrationProcedure) -> tuple[CheckResult, ...]:
    """The gates for what has been run (a step not run has no check: ``check_validated`` then names it
    missing). Limits from ``limits``."""
    lim = self.limits
    out: list[CheckResult] = []
    if self.intrinsics is not None:
        out.append(CheckResult("intrinsics.rms_px", self.intrinsics.rms_px, lim.intrinsics_rms_px, "px"))
    if self.frame_alignment is not None:
        out.append(CheckResult("frame_alignment.flagged_touches", len(self.frame_alignment.flags.flagged),
                               lim.flagged_touches, "touches"))
    if self.hand_eye is not None and self.hand_eye.reprojection_rms_px is not None:
        out.append(CheckResult("hand_eye.reprojection_rms_px", self.hand_eye.reprojection_rms_px,
                               lim.hand_eye_reprojection_rms_px, "px"))
    if self.depth is not None:
        out.append(CheckResult("depth.cv_rms_mm", self.depth.cv_rms_mm, lim.depth_cv_rms_mm, "mm"))
        out.append(CheckResult("depth.view_bias_max_mm", self.depth.view_bias_max_mm, lim.depth_view_bias_max_mm,
                               "mm"))
    if self.gun_tcp is not None:
        out.append(CheckResult("gun_tcp.flagged_touches", len(self.gun_tcp.flags.flagged), lim.flagged_touches,
                               "touches"))
        out.append(CheckResult("gun_tcp.std_max_mm", float(self.gun_tcp.std_mm.max()), lim.gun_tcp_std_max_mm,
                               "mm"))
    if self.probe is not None:
        out.append(CheckResult("board.probe_max_mm", self.probe.max_mm, self.probe.tolerance_mm, "mm"))
    if self.probe_depth is not None:
        out.append(CheckResult("board.depth_probe_rms_mm", self.probe_depth.rms_mm, lim.board_depth_probe_rms_mm,
                               "mm"))
        out.append(CheckResult("board.depth_probe_max_mm", self.probe_depth.max_mm, self.probe_depth.tolerance_mm,
                               "mm"))
    return tuple(out)


__all__ = ["procedure_checks", "procedure_metrics"]
