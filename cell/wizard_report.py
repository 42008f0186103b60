"""The figures the wizard and ``rebar-cell validate`` print: coverage, per-view errors, residuals, the
paper's Table 3 and the probe check. Pure formatting (strings and rich tables) from calibration results.

Units: px for image errors, mm and degrees for geometry.
"""

from __future__ import annotations

import numpy as np
from rich.table import Table

from calibration.coverage import Coverage
from calibration.depth_fit import DepthFit
from calibration.frame_alignment import FrameAlignment, TouchesFlagged
from calibration.hand_eye import HandEyeResult
from calibration.intrinsics import IntrinsicsResult
from calibration.local_correction import CorrectionFit
from calibration.tool_tcp import TcpFit, TcpTouchFlagged
from calibration.transforms import Matrix4, rotation_angle_deg
from calibration.validation import DisplacementReport, ProbeCheck


def coverage_text(coverage: Coverage | None) -> str:
    """The coverage grid ('#' covered, '.' empty) with its share and the image corners."""
    if coverage is None:
        return "coverage: no board seen yet"
    corners = "all four image corners covered" if coverage.complete else "image corners still missing"
    grid = "\n".join("    " + line for line in coverage.as_text().splitlines())
    return f"coverage {100 * coverage.fraction:.0f} % of the image, {corners}:\n{grid}"


def intrinsics_text(result: IntrinsicsResult) -> str:
    """Per-view RMS and the coefficient table (the paper's Tables 1 and 2)."""
    views = ", ".join(f"#{v.index} {v.rms_px:.3f}" for v in result.views)
    fx, sfx = result.coefficients["fx"]
    return (f"{len(result.views)} views used; per-view RMS (px): {views}\n{result.table()}\n"
            f"focal uncertainty σ(fx) = {100 * sfx / fx:.3f} %")


def touch_text(index: int, total: int, label: str, point: np.ndarray, fit: FrameAlignment | None) -> str:
    """One live line per touch: where the probe was and the running fit's leave-one-out residuals."""
    where = ", ".join(f"{v:.1f}" for v in point)
    head = f"touch {index}/{total} {label}: probe at ({where}) mm"
    if fit is None:
        return f"{head}; residuals after a few more touches spread over the board"
    return (f"{head}; fit RMS {fit.rms_mm:.2f} mm, leave-one-out RMS {fit.loo_rms_mm:.2f} mm, "
            f"this touch {fit.loo_residuals_mm[-1]:.2f} mm, worst {fit.loo_residuals_mm.max():.2f} mm")


def _residual_list(residuals: np.ndarray, flagged: tuple[int, ...]) -> str:
    """Each touch's residual (1-based), the flagged ones marked with '!'."""
    return ", ".join(f"{i + 1}: {r:.2f}{'!' if i in flagged else ''}" for i, r in enumerate(residuals))


def alignment_text(fit: FrameAlignment) -> str:
    lines = [f"T_base_board from {fit.residuals_mm.size} touches ({fit.method}): fit RMS {fit.rms_mm:.3f} mm, "
             f"leave-one-out RMS {fit.loo_rms_mm:.3f} mm (max {fit.loo_residuals_mm.max():.3f} mm), "
             f"board print scale {fit.scale:.5f} ± {fit.scale_std:.5f}",
             f"leave-one-out residual per touch (mm; limit {fit.flags.limit_mm:.2f}): "
             + _residual_list(fit.loo_residuals_mm, fit.flags.flagged)]
    if fit.message:
        lines.append("WARNING: " + fit.message)
    return "\n".join(lines)


def depth_text(fit: DepthFit) -> str:
    """The depth model and how well it fits: the sensor's offset and scale, the wiggling (if fitted),
    the tilt, each candidate's held-out error, and the views' residual biases."""
    m = fit.model
    cands = ", ".join(f"{c.name} {c.cv_rms_mm:.3f}" for c in fit.candidates)
    return (f"depth model ({fit.chosen}) from {fit.view_bias_mm.size} views, {fit.samples} samples, ranges "
            f"{m.range_mm[0]:.0f}-{m.range_mm[1]:.0f} mm: the sensor reads {100 * (m.sensor_scale - 1):+.3f} % "
            f"{m.sensor_offset_mm:+.2f} mm in range; registration tilt ({m.tilt[0]:+.2e}, {m.tilt[1]:+.2e}) "
            f"({fit.tilt_t[0]:.1f}σ, {fit.tilt_t[1]:.1f}σ)\n"
            f"held-out patch RMS per model (mm): {cands}\n"
            f"view bias after correction: max {fit.view_bias_max_mm:.2f} mm (straight line alone: "
            f"{np.max(np.abs(fit.line_only_view_bias_mm)):.2f} mm); pixel RMS {fit.rms_mm:.2f} mm")


def gun_tcp_text(fit: TcpFit, T_flange_gun_drawing: Matrix4) -> str:
    """The measured gun TCP against its drawing, and each touch's leave-one-out residual."""
    drawing = np.asarray(T_flange_gun_drawing, float)[:3, 3]
    moved = float(np.linalg.norm(fit.t_flange_mm - drawing))
    return (f"gun TCP {np.round(fit.t_flange_mm, 2).tolist()} mm in the flange frame ({moved:.2f} mm from the "
            f"drawing's {np.round(drawing, 2).tolist()}), ±{np.round(fit.std_mm, 2).tolist()} mm (1σ); mark at "
            f"{np.round(fit.point_base_mm, 1).tolist()} mm; fit RMS {fit.rms_mm:.2f} mm over "
            f"{fit.residuals_mm.size} touches, tool axes spread {fit.tilt_spread_deg:.0f}°\n"
            f"leave-one-out residual per touch (mm; limit {fit.flags.limit_mm:.2f}): "
            + _residual_list(fit.loo_residuals_mm, fit.flags.flagged))


def correction_text(fit: CorrectionFit) -> str:
    """The local correction of the vision's points and how it was chosen."""
    c = fit.correction
    kind = "constant" if c.is_constant else "affine over the mat"
    affine = "" if fit.affine_loo_rms_mm is None else f", affine {fit.affine_loo_rms_mm:.2f}"
    return (f"local correction ({kind}, {c.touches} touches): {np.round(c.offset_mm, 2).tolist()} mm "
            f"({c.magnitude_mm:.2f} mm) added to the vision's points; leave-one-out RMS constant "
            f"{fit.constant_loo_rms_mm:.2f}{affine} mm")


def flagged_text(exc: TouchesFlagged | TcpTouchFlagged) -> str:
    """What to do about flagged touches."""
    return f"{exc} (the other touches stand; redo only the flagged one)"


def hand_eye_text(result: HandEyeResult, T_flange_camera_before: Matrix4) -> str:
    X, X0 = result.T_flange_camera, np.asarray(T_flange_camera_before, float)
    moved = float(np.linalg.norm(X[:3, 3] - X0[:3, 3]))
    turned = rotation_angle_deg(X[:3, :3], X0[:3, :3])
    lines = [f"T_flange_camera ({result.method}): translation {np.round(X[:3, 3], 2).tolist()} mm; "
             f"changed by {moved:.2f} mm and {turned:.3f}° from the starting calibration",
             f"PARK vs DANIILIDIS: {result.disagreement_mm:.3f} mm, {result.disagreement_deg:.4f}°; "
             f"board scatter {result.board_scatter_mm:.3f} mm, {result.board_scatter_deg:.4f}°"]
    if result.reprojection_rms_px is not None:
        lines.append(f"joint reprojection RMS {result.reprojection_rms_px:.3f} px")
    lines += [f"WARNING: {w}" for w in result.warnings]
    return "\n".join(lines)


def _xyz(p: tuple[float, float, float]) -> str:
    return ", ".join(f"{v:.1f}" for v in p)


def displacement_table(report: DisplacementReport, title: str) -> Table:
    """The paper's Table 3: original and moved position, commanded vs measured displacement, inaccuracy."""
    table = Table(title=title, title_justify="left")
    for name in ("#", "original (x, y, z) mm", "moved (x, y, z) mm", "measured Δ (x, y, z) mm",
                 "commanded mm", "measured mm", "inaccuracy mm"):
        table.add_column(name, justify="right")
    for i, r in enumerate(report.rows, start=1):
        delta = tuple(b - a for a, b in zip(r.original_mm, r.moved_mm, strict=True))
        table.add_row(str(i), _xyz(r.original_mm), _xyz(r.moved_mm), _xyz(delta),  # type: ignore[arg-type]
                      f"{r.commanded_mm:.2f}", f"{r.measured_mm:.2f}", f"{r.inaccuracy_mm:.3f}")
    table.caption = (f"mean inaccuracy {report.mean_inaccuracy_mm:.3f} mm, max {report.max_inaccuracy_mm:.3f} mm. "
                     f"NOTE: {report.note}")
    return table


def probe_text(check: ProbeCheck) -> str:
    verdict = "PASS" if check.passed else "FAIL"
    mean = ", ".join(f"{v:+.2f}" for v in check.mean_error_mm)
    return (f"probe check at {check.points} points (vision − probe): RMS {check.rms_mm:.2f} mm, "
            f"p95 {check.p95_mm:.2f} mm, max {check.max_mm:.2f} mm; XY RMS {check.xy_rms_mm:.2f} / max "
            f"{check.xy_max_mm:.2f} mm; Z RMS {check.z_rms_mm:.2f} / max {check.z_max_mm:.2f} mm; mean error "
            f"({mean}) mm — {verdict} against {check.tolerance_mm:.2f} mm")
