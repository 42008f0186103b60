"""How the cell asks vision for crossings: with the gun's clearance, so that crossings the nose can't
reach are never planned. (Vision alone reports every crossing it sees; the runner also checks the depth
around each tie point before it goes down.)"""

from __future__ import annotations

from vision import Detection, GridParams, detect_capture
from vision.capture import Capture
from vision.clearance import ClearanceParams


def cell_detection_params(method: str, clearance: ClearanceParams | None = None) -> GridParams | None:
    """The detector parameters the cell uses for ``method``: the default detector drops crossings within
    the gun's clearance of clutter's footprint; the seed has no such notion."""
    if method != "default":
        return None
    return GridParams(clutter_margin_mm=(clearance or ClearanceParams()).radius_mm)


def detect_for_cell(capture: Capture, method: str, clearance: ClearanceParams | None = None) -> Detection:
    """``vision.detect_capture`` with the cell's parameters (see ``cell_detection_params``)."""
    return detect_capture(capture, method, cell_detection_params(method, clearance))
