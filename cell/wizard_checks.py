"""The wizard's gates beyond the procedure's: the mat validation's checks, whether a record is complete
(every required check present, and all passed), and the summary the operator reads before saving.

Units: mm.
"""

from __future__ import annotations

from calibration.gates import REQUIRED_CHECKS, CheckResult, GateLimits, ValidationRecord
from cell.wizard_validate import MatValidation


def mat_checks(mat: MatValidation, limits: GateLimits) -> list[CheckResult]:
    """The mat validation's gates: the probe check at the crossings from the job's stations (the chain
    that ties; with a fitted correction, its leave-one-out errors): its RMS, its lateral max and its 3D
    max; the correction's size (a large one means a step above went wrong); and the displacement test as
    a sanity check (a limit well above its noise; it cannot see an offset)."""
    d = mat.decisive
    checks = [CheckResult("mat.probe_rms_mm", d.rms_mm, limits.mat_probe_rms_mm, "mm"),
              CheckResult("mat.probe_xy_max_mm", d.xy_max_mm, limits.mat_probe_xy_max_mm, "mm"),
              CheckResult("mat.probe_max_mm", d.max_mm, limits.mat_probe_max_mm, "mm"),
              CheckResult("mat.displacement_max_mm", mat.displacement.max_inaccuracy_mm,
                          limits.mat_displacement_max_mm, "mm")]
    if mat.correction is not None:
        checks.append(CheckResult("mat.correction_mm", mat.correction.correction.magnitude_mm,
                                  limits.mat_correction_max_mm, "mm"))
    return checks


def complete(record: ValidationRecord) -> bool:
    return record.passed and all(record.get(name) is not None for name in REQUIRED_CHECKS)


def checks_text(record: ValidationRecord) -> str:
    lines = ["Checks:"] + [f"  {c.describe()}" for c in record.checks]
    missing = [name for name in REQUIRED_CHECKS if record.get(name) is None]
    if missing:
        lines.append("  missing: " + ", ".join(missing))
    lines.append("All checks passed." if complete(record) else "NOT validated: nothing will be saved.")
    return "\n".join(lines)


__all__ = ["checks_text", "complete", "mat_checks"]
