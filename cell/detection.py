"""How the cell asks vision for crossings: with the gun's clearance, so that crossings the nose can't
reach are never planned. (Vision alone reports every crossing it sees; the runner also checks the depth
around each tie point before it goes down, with the same clearance.)"""

from __future__ import annotations

from vision import Detection, GridParams, detect_capture
from vision.capture import Capture
from vision.clearance import ClearanceParams


def detect_for_cell(capture: Capture, method: str, clearance: ClearanceParams | None = None) -> Detection:
    """``vision.detect_capture`` with the cell's parameters: the default detector drops crossings within
    the gun's clearance (``clearance``, else ``ClearanceParams()``) of clutter's footprint; the seed has
    no such notion."""
    params = GridParams(clutter_margin_mm=(clearance or ClearanceParams()).radius_mm) if method == "default" else None
    return detect_capture(capture, method, params)
