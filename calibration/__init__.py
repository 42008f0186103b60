"""Calibration of the cell: camera intrinsics, probe frame alignment, hand-eye, validation, and the
calibration file. Pure maths (no device, cell or sim imports); see docs/calibration.md."""
