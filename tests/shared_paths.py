"""Where the shared example capture (from another renderer) lives: beside the checkout, as the guide
puts it (``../shared``), or at the workplace's fixed path when the checkout is elsewhere."""

from __future__ import annotations

from pathlib import Path

_CANDIDATES = (
    Path(__file__).resolve().parents[1].parent / "shared" / "examples" / "capture",
    Path("/work/shared/examples/capture"),
)

EXAMPLE_CAPTURE = next((p for p in _CANDIDATES if p.is_dir()), _CANDIDATES[0])
