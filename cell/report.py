"""``report.png``: one picture of a job, for the operator's phone and the engineer's first look.

The mat from above with the stations' footprints, every crossing coloured (and shaped, for colour-blind
eyes) by its outcome, the tour the gun took, and the summary's figures beside it. The mat's longer side
runs across the picture; the axes name the base frame's axes so nothing is mirrored. Drawn with
matplotlib's Agg canvas (no display, no global pyplot state).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from cell.outcomes import COLOURS, GOOD, Outcome
from cell.report_data import ReportData, load_report_data

REPORT_FILE = "report.png"
WIDTH_IN, HEIGHT_IN, DPI = 16.0, 9.0, 100
"""1600 x 900 px: wide enough for a phone held sideways, with 14-pt text still readable there."""

_MARKERS: dict[Outcome, tuple[str, bool]] = {  # marker, filled
    Outcome.TIED: ("o", True), Outcome.TIED_OFF: ("o", True), Outcome.OFF_CROSSING: ("X", True),
    Outcome.FAILED: ("P", True), Outcome.SKIPPED: ("s", True), Outcome.OBSTRUCTED: ("^", True),
    Outcome.PLANNED: ("o", False), Outcome.MISSED: ("D", False),
}
_FIGURES = (  # summary key, label, format
    ("crossings_found", "crossings found", "{:d}"), ("crossings_true", "crossings (sim truth)", "{:d}"),
    ("ties_done", "tied", "{:d}"), ("ties_failed", "failed", "{:d}"), ("ties_skipped", "skipped", "{:d}"),
    ("ties_off_crossing", "off their crossing", "{:d}"), ("ties_missed", "missed (sim)", "{:d}"),
    ("double_ties", "tied twice", "{:d}"), ("tie_error_mm_mean", "tie error mean", "{:.2f} mm"),
    ("tie_error_mm_p95", "tie error p95", "{:.2f} mm"), ("tie_error_mm_max", "tie error max", "{:.2f} mm"),
    ("sim_time_s", "sim time", "{:.0f} s"), ("wall_time_s", "wall time", "{:.0f} s"),
    ("cycle_time_per_tie_s", "cycle per tie", "{:.2f} s"), ("ties_per_hour", "ties per hour", "{:.0f}"),
    ("parts", "parts (resumes + 1)", "{:d}"),
)


def render_report(run_dir: Path, out: Path) -> Path:
    """Draw the run folder's report into ``out`` (replaced atomically). Raises ReportError."""
    data = load_report_data(run_dir)
    figure = draw_report(data)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".png", dir=out.parent)
    os.close(fd)
    try:
        FigureCanvasAgg(figure).print_png(tmp)
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return out


def draw_report(data: ReportData) -> Figure:
    figure = Figure(figsize=(WIDTH_IN, HEIGHT_IN), dpi=DPI, layout="constrained")
    mat_axes, side = figure.subplots(1, 2, width_ratios=[3.0, 1.0])
    state = (data.summary or {}).get("state", "unknown")
    name = "/".join(data.run_dir.resolve().parts[-2:])  # runs/<timestamp>: where to find it again
    figure.suptitle(f"Job {name}: {state}", fontsize=22, fontweight="bold")
    _draw_mat(mat_axes, data)
    _draw_side(side, data)
    return figure


def _draw_mat(ax: Any, data: ReportData) -> None:
    view = _View.fitting(data)
    if data.layout.mat_outline_mm is not None:
        ring = view.xy(np.vstack([data.layout.mat_outline_mm, data.layout.mat_outline_mm[:1]]))
        ax.fill(ring[:, 0], ring[:, 1], color="#eeeeee", zorder=0)
        ax.plot(ring[:, 0], ring[:, 1], color="#888888", lw=1.5, zorder=1)
    for index, corners in data.layout.footprints_mm.items():
        loop = view.xy(np.vstack([corners, corners[:1]]))
        ax.plot(loop[:, 0], loop[:, 1], ls="--", lw=1.2, color="#6a6aa0", zorder=1)
        centre = loop[:-1].mean(axis=0)
        ax.text(centre[0], centre[1], f"S{index}", fontsize=16, color="#6a6aa0", alpha=0.55, ha="center",
                va="center", zorder=1)
    _draw_bases(ax, view, data)
    if len(data.tour_mm) > 1:
        tour = view.xy(data.tour_mm)
        ax.plot(tour[:, 0], tour[:, 1], color="#444444", lw=1.0, alpha=0.6, zorder=2)
        ax.plot(*tour[0], marker=">", ms=12, color="#444444", zorder=2)
    for mark in data.crossings:
        if mark.landed_mm is not None and mark.outcome not in GOOD:
            line = view.xy(np.array([mark.position_mm, mark.landed_mm]))
            ax.plot(line[:, 0], line[:, 1], color=_rgb(mark.outcome), lw=1.5, zorder=3)
            ax.plot(*line[1], marker=".", ms=7, color=_rgb(mark.outcome), zorder=3)
    for outcome in Outcome:
        points = _points(data, outcome)
        if not len(points):
            continue
        xy = view.xy(points)
        marker, filled = _MARKERS[outcome]
        colour = _rgb(outcome)
        ax.scatter(xy[:, 0], xy[:, 1], s=150, marker=marker, c=[colour] if filled else "none",
                   edgecolors=[colour], linewidths=2.0, zorder=4)
    for mark in data.crossings:
        if mark.outcome not in GOOD:
            x, y = view.xy(mark.position_mm[None, :])[0]
            ax.annotate(str(mark.crossing_id), (x, y), xytext=(7, 7), textcoords="offset points", fontsize=12,
                        color=_rgb(mark.outcome), zorder=5)
    ax.set_aspect("equal")
    ax.set_xlabel(view.h_label, fontsize=14)
    ax.set_ylabel(view.v_label, fontsize=14)
    ax.tick_params(labelsize=12)
    if view.v_inverted:
        ax.invert_yaxis()
    ax.grid(alpha=0.25)
    ax.set_title("The mat from above: crossings by outcome, station footprints (S), bases (B), the gun's tour",
                 fontsize=15)


def _draw_bases(ax: Any, view: _View, data: ReportData) -> None:
    """Each placement of the arm's base: planned (hollow) and where it was measured to stand (filled)."""
    for index, T in data.layout.bases_mm.items():
        planned = view.xy(T[:3, 3][None, :])[0]
        ax.plot(*planned, marker="s", ms=16, mfc="none", mec="#d08020", mew=2.0, zorder=2)
        ax.annotate(f"B{index + 1}", tuple(planned), xytext=(10, -16), textcoords="offset points", fontsize=14,
                    color="#d08020", zorder=2)
        measured = data.bases_measured_mm.get(index)
        if measured is not None:
            ax.plot(*view.xy(measured[:3, 3][None, :])[0], marker="s", ms=10, color="#d08020", zorder=2)


def _draw_side(ax: Any, data: ReportData) -> None:
    ax.axis("off")
    handles = []
    for outcome in Outcome:
        n = data.count(outcome)
        if n == 0 and outcome not in (Outcome.TIED,):
            continue
        marker, filled = _MARKERS[outcome]
        colour = _rgb(outcome)
        handles.append(Line2D([], [], ls="", marker=marker, ms=13, mew=2, color=colour,
                              markerfacecolor=colour if filled else "none", label=f"{outcome.value}: {n}"))
    if len(data.tour_mm) > 1:
        handles.append(Line2D([], [], color="#444444", lw=1.5, label="tour (from >)"))
    ax.legend(handles=handles, loc="upper left", fontsize=14, frameon=False, title="Crossings",
              title_fontsize=15, alignment="left")
    lines = []
    for key, label, fmt in _FIGURES:
        value = (data.summary or {}).get(key)
        if value is None:
            continue
        lines.append(f"{label:<22}{fmt.format(int(value) if fmt == '{:d}' else float(value)):>10}")
    if not lines:
        lines = ["no summary yet (the part did not finish)"]
    ax.text(0.0, 0.42, "\n".join(lines), transform=ax.transAxes, fontsize=13, family="monospace", va="top")


def _points(data: ReportData, outcome: Outcome) -> NDArray[np.float64]:
    if outcome is Outcome.MISSED:
        return np.zeros((0, 3)) if data.missed_mm is None else data.missed_mm
    return np.array([m.position_mm for m in data.crossings if m.outcome is outcome], dtype=float).reshape(-1, 3)


def _rgb(outcome: Outcome) -> tuple[float, float, float]:
    r, g, b = COLOURS[outcome]
    return (r / 255, g / 255, b / 255)


class _View:
    """The mat frame (the first placement's base frame) to the picture: the longer side across; when that
    is y, x runs down the page (a rotation of the view from above, not a mirror)."""

    def __init__(self, swap: bool) -> None:
        self.swap = swap
        self.h_label = "mat y (mm)" if swap else "mat x (mm)"
        self.v_label = "mat x (mm)" if swap else "mat y (mm)"
        self.v_inverted = swap

    @classmethod
    def fitting(cls, data: ReportData) -> _View:
        parts = [data.layout.mat_outline_mm] if data.layout.mat_outline_mm is not None else []
        parts += [m.position_mm[None, :2] for m in data.crossings]
        if not parts:
            return cls(False)
        xy = np.vstack([np.asarray(p, dtype=float)[:, :2] for p in parts])
        extent = xy.max(axis=0) - xy.min(axis=0)
        return cls(bool(extent[1] > extent[0]))

    def xy(self, points_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        p = np.asarray(points_mm, dtype=float).reshape(len(points_mm), -1)[:, :2]
        return p[:, ::-1] if self.swap else p
