"""What the fake controller's tool can touch: solids in the base frame (mm), read from and written to JSON.

The simulator describes the mat it built (bars as cylinders, the floor or table as a horizontal plane,
anything else as boxes) and hands the file to the fake with ``--contact-surface FILE``; during a
contact move the fake stops the TCP where the tool tip meets the first of them. The format is in
docs/ur-fake-controller.md ("Contact surface"). The loader is strict, as the project's configuration
is: an unknown key, a missing one, a wrong type, NaN or a non-positive size is an error naming it.

Geometry works on the tool tip as a point: ``first_entry(p0, p1)`` is where the straight segment from
``p0`` to ``p1`` first enters a solid that does not already hold ``p0`` (a move that starts in contact
must leave it first, as UR's contact detection waits for no contact before it arms).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vector3 = NDArray[np.float64]
FORMAT = "rebar-cell/contact-surface"
VERSION = 1
_INF = math.inf


class ContactSurfaceError(ValueError):
    """A contact-surface file that does not follow the format; the message names the offending entry."""


def _interval_slab(p: float, d: float, lo: float, hi: float) -> tuple[float, float]:
    """The t with lo <= p + t d <= hi (an interval, possibly empty or unbounded)."""
    if abs(d) < 1e-15:
        return (-_INF, _INF) if lo <= p <= hi else (_INF, -_INF)
    a, b = (lo - p) / d, (hi - p) / d
    return (a, b) if a <= b else (b, a)


@dataclass(frozen=True)
class HorizontalPlane:
    """Solid below the height ``z_mm`` (a floor or a table top), everywhere in x and y."""

    z_mm: float

    def interval(self, p: Vector3, d: Vector3) -> tuple[float, float]:
        return _interval_slab(float(p[2]), float(d[2]), -_INF, self.z_mm)

    def to_json(self) -> dict[str, Any]:
        return {"type": "plane", "z_mm": self.z_mm}


@dataclass(frozen=True)
class Cylinder:
    """A bar: the solid cylinder of ``radius_mm`` about the axis from ``start_mm`` to ``end_mm`` (flat ends)."""

    start_mm: tuple[float, float, float]
    end_mm: tuple[float, float, float]
    radius_mm: float

    def interval(self, p: Vector3, d: Vector3) -> tuple[float, float]:
        a = np.asarray(self.start_mm, dtype=float)
        axis = np.asarray(self.end_mm, dtype=float) - a
        length = float(np.linalg.norm(axis))
        u = axis / length
        rel = p - a
        t_axis = _interval_slab(float(rel @ u), float(d @ u), 0.0, length)
        # Perpendicular parts: |rel_perp + t d_perp| <= r.
        rp = rel - (rel @ u) * u
        dp = d - (d @ u) * u
        qa, qb, qc = float(dp @ dp), 2.0 * float(rp @ dp), float(rp @ rp) - self.radius_mm**2
        if qa < 1e-15:
            t_radial = (-_INF, _INF) if qc <= 0 else (_INF, -_INF)
        else:
            disc = qb * qb - 4 * qa * qc
            if disc < 0:
                return _INF, -_INF
            root = math.sqrt(disc)
            t_radial = ((-qb - root) / (2 * qa), (-qb + root) / (2 * qa))
        return max(t_axis[0], t_radial[0]), min(t_axis[1], t_radial[1])

    def to_json(self) -> dict[str, Any]:
        return {"type": "cylinder", "start_mm": list(self.start_mm), "end_mm": list(self.end_mm),
                "radius_mm": self.radius_mm}


@dataclass(frozen=True)
class Box:
    """A solid box of ``size_mm`` (x, y, z extents) centred on ``centre_mm``, turned by ``yaw_rad`` about z."""

    centre_mm: tuple[float, float, float]
    size_mm: tuple[float, float, float]
    yaw_rad: float = 0.0

    def interval(self, p: Vector3, d: Vector3) -> tuple[float, float]:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        R_T = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # base -> box axes
        pl = R_T @ (p - np.asarray(self.centre_mm, dtype=float))
        dl = R_T @ d
        lo, hi = -_INF, _INF
        for k in range(3):
            half = self.size_mm[k] / 2.0
            a, b = _interval_slab(float(pl[k]), float(dl[k]), -half, half)
            lo, hi = max(lo, a), min(hi, b)
        return lo, hi

    def to_json(self) -> dict[str, Any]:
        return {"type": "box", "centre_mm": list(self.centre_mm), "size_mm": list(self.size_mm),
                "yaw_rad": self.yaw_rad}


Solid = HorizontalPlane | Cylinder | Box


@dataclass(frozen=True)
class TouchModel:
    """How a touch ends, in mm along the move (see docs/ur-fake-controller.md, "Contact surface").

    ``overshoot_mm``: how far past the surface the tool tip has gone when the force threshold trips
    (the compliance of tool, bar and arm at the threshold); the arm then brakes (``stopl(3)``) and, as
    ur_rtde's script does, moves back to where the contact began, which the fake puts ``rest_mm`` past
    the surface. ``noise_mm``: the standard deviation of both, per touch.
    """

    overshoot_mm: float = 0.3
    rest_mm: float = 0.05
    noise_mm: float = 0.02

    def to_json(self) -> dict[str, Any]:
        return {"overshoot_mm": self.overshoot_mm, "rest_mm": self.rest_mm, "noise_mm": self.noise_mm}


@dataclass(frozen=True)
class ContactSurface:
    """The solids the tool can touch (base frame, mm) and how a touch ends."""

    solids: tuple[Solid, ...] = ()
    touch: TouchModel = field(default_factory=TouchModel)

    def contains(self, p_mm: ArrayLike) -> bool:
        """Whether the point (mm) lies in (or on) a solid."""
        p = np.asarray(p_mm, dtype=float)
        d = np.zeros(3)
        return any(lo <= 0.0 <= hi for lo, hi in (s.interval(p, d) for s in self.solids))

    def first_entry(self, p0_mm: ArrayLike, p1_mm: ArrayLike) -> float | None:
        """The fraction (0..1] of the segment ``p0 -> p1`` (mm) at which it first enters a solid that does
        not hold ``p0``; None when it enters none."""
        p0 = np.asarray(p0_mm, dtype=float)
        d = np.asarray(p1_mm, dtype=float) - p0
        best: float | None = None
        for solid in self.solids:
            lo, hi = solid.interval(p0, d)
            if lo > hi or lo <= 0.0 <= hi or lo > 1.0 or hi < 0.0:
                continue
            if best is None or lo < best:
                best = lo
        return best

    # ----- the file format --------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "frame": "base", "units": "mm",
                "touch": self.touch.to_json(), "surfaces": [s.to_json() for s in self.solids]}

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the JSON file atomically (a reader never sees half a file)."""
        target = Path(path)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=target.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(self.to_json(), f, indent=2)
                f.write("\n")
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def from_json(cls, data: Any) -> ContactSurface:
        """Raises ContactSurfaceError for anything that does not follow the format."""
        obj = _object(data, "the file", required={"format", "version", "frame", "units", "surfaces"},
                      optional={"touch"})
        if obj["format"] != FORMAT:
            raise ContactSurfaceError(f"format must be {FORMAT!r}, got {obj['format']!r}")
        if obj["version"] != VERSION or isinstance(obj["version"], bool):
            raise ContactSurfaceError(f"version must be {VERSION}, got {obj['version']!r}")
        if obj["frame"] != "base" or obj["units"] != "mm":
            raise ContactSurfaceError(f"frame must be 'base' and units 'mm', got {obj['frame']!r}, {obj['units']!r}")
        touch = TouchModel()
        if "touch" in obj:
            t = _object(obj["touch"], "touch", required=set(), optional={"overshoot_mm", "rest_mm", "noise_mm"})
            touch = TouchModel(**{k: _number(v, f"touch.{k}", minimum=0.0) for k, v in t.items()})
        if not isinstance(obj["surfaces"], list):
            raise ContactSurfaceError("surfaces must be a list")
        return cls(tuple(_solid(s, f"surfaces[{i}]") for i, s in enumerate(obj["surfaces"])), touch)

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> ContactSurface:
        """Raises ContactSurfaceError (also for a file that is not JSON) or OSError."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ContactSurfaceError(f"{path}: not JSON: {exc}") from exc
        try:
            return cls.from_json(data)
        except ContactSurfaceError as exc:
            raise ContactSurfaceError(f"{path}: {exc}") from exc


def _object(data: Any, where: str, *, required: set[str], optional: set[str]) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ContactSurfaceError(f"{where} must be a JSON object")
    missing = required - data.keys()
    unknown = data.keys() - required - optional
    if missing:
        raise ContactSurfaceError(f"{where}: missing {sorted(missing)}")
    if unknown:
        raise ContactSurfaceError(f"{where}: unknown keys {sorted(unknown)}")
    return data


def _number(value: Any, where: str, *, minimum: float | None = None, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ContactSurfaceError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ContactSurfaceError(f"{where} must be positive, got {value!r}")
    if minimum is not None and value < minimum:
        raise ContactSurfaceError(f"{where} must be at least {minimum}, got {value!r}")
    return float(value)


def _vector(value: Any, where: str, *, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ContactSurfaceError(f"{where} must be a list of three numbers, got {value!r}")
    x, y, z = (_number(v, f"{where}[{i}]", positive=positive) for i, v in enumerate(value))
    return x, y, z


def _solid(data: Any, where: str) -> Solid:
    if not isinstance(data, dict) or "type" not in data:
        raise ContactSurfaceError(f"{where} must be an object with a 'type'")
    kind = data["type"]
    if kind == "plane":
        obj = _object(data, where, required={"type", "z_mm"}, optional={"name"})
        return HorizontalPlane(_number(obj["z_mm"], f"{where}.z_mm"))
    if kind == "cylinder":
        obj = _object(data, where, required={"type", "start_mm", "end_mm", "radius_mm"}, optional={"name"})
        start, end = _vector(obj["start_mm"], f"{where}.start_mm"), _vector(obj["end_mm"], f"{where}.end_mm")
        if math.dist(start, end) <= 0:
            raise ContactSurfaceError(f"{where}: start_mm and end_mm must differ")
        return Cylinder(start, end, _number(obj["radius_mm"], f"{where}.radius_mm", positive=True))
    if kind == "box":
        obj = _object(data, where, required={"type", "centre_mm", "size_mm"}, optional={"yaw_rad", "name"})
        return Box(_vector(obj["centre_mm"], f"{where}.centre_mm"),
                   _vector(obj["size_mm"], f"{where}.size_mm", positive=True),
                   _number(obj.get("yaw_rad", 0.0), f"{where}.yaw_rad"))
    raise ContactSurfaceError(f"{where}: type must be 'plane', 'cylinder' or 'box', got {kind!r}")


__all__ = ["Box", "ContactSurface", "ContactSurfaceError", "Cylinder", "HorizontalPlane", "TouchModel"]
