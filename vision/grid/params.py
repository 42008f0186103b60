"""The default grid detector's knobs (``GridParams``), kept apart so that the detector's stages can
read them without importing the pipeline that runs them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GridParams:
    """Knobs of the default detector (lengths in mm unless named _px)."""

    nominal_bar_mm: float = 12.0          # sets the working pixel (this bar PX_PER_BAR wide on the plane)
    # Crossings on clutter's footprint are always dropped; this far from it (in plan) too. By default
    # (0) vision reports every other crossing it sees: whether the gun's nose has room is the cell's
    # question, and the cell passes its clearance here (cell.detection) besides checking the depth
    # again before each tie.
    clutter_margin_mm: float = 0.0
    clutter_trim_mm: float = 8.0          # band pixels this close to clutter are ignored (box sides)
    end_margin_widths: float = 1.0        # how far past a bar's seen end a crossing may lie
    min_support: float = 0.5              # fraction of mask at the crossing
    extend_fraction: float = 0.5          # how far (fraction of the frame width) past its seen ends a
                                          # bar may be extended to a crossing that shows local evidence
    border_margin_px: float = 0.0         # crossings closer to the image border are dropped
    hidden_tolerance_mm: float = 15.0     # a tie whose pixel shows something this much nearer is hidden


__all__ = ["GridParams"]
