"""Vision: find the top layer's crossings in RGB-D frames. Pure: arrays and parameters in, frozen
dataclasses out."""

from vision.api import METHODS, detect_capture, detect_crossings, prepare_camera
from vision.grid.pipeline import GridParams
from vision.seed.pipeline import SeedParams
from vision.types import Crossing, Detection

__all__ = ["METHODS", "Crossing", "Detection", "GridParams", "SeedParams", "detect_capture", "detect_crossings",
           "prepare_camera"]
