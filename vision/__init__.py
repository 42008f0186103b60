"""Vision: find the top layer's crossings in RGB-D frames. Pure: arrays and parameters in, frozen
dataclasses out.

The names below are loaded on first use, so that importing a light module such as ``vision.capture``
(which every device driver does) does not pull in the whole detection pipeline.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vision.api import METHODS, detect_capture, detect_crossings, prepare_camera
    from vision.grid.pipeline import GridParams
    from vision.seed.pipeline import SeedParams
    from vision.types import Crossing, Detection

_WHERE = {
    "METHODS": "vision.api", "detect_capture": "vision.api", "detect_crossings": "vision.api",
    "prepare_camera": "vision.api", "GridParams": "vision.grid.pipeline", "SeedParams": "vision.seed.pipeline",
    "Crossing": "vision.types", "Detection": "vision.types",
}

__all__ = ["METHODS", "Crossing", "Detection", "GridParams", "SeedParams", "detect_capture", "detect_crossings",
           "prepare_camera"]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'vision' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value
