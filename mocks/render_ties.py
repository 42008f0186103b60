"""The wire of an earlier tie at a tied crossing: its geometry, and casting it into the G-buffer.

A tying tool (or a fixer's pliers) wraps annealed wire, 1.2-1.6 mm thick, diagonally round the two bars
of a crossing, once or twice (tools such as the MAX TwinTier feed two wires side by side), pulls it
tight and twists the two ends into a pigtail 10-25 mm long that sticks out from a corner of the
crossing, bent anywhere from nearly flat to nearly upright. The wire is black annealed steel (dark,
slightly oily, sometimes lightly rusted) or galvanised (zinc grey and shiny).

Geometry (mat frame, mm): the loop lies in a vertical plane through the crossing along one of its two
diagonals, turned a few degrees at random. That plane cuts each bar in an ellipse (semi-axes r / sin(phi)
along the plane, r vertically, phi the angle between the diagonal and the bar); a taut loop is the
convex hull of the two ellipses, grown by the wire's radius and a little slack. The pigtail is a double
helix of the two ends, rooted on the upper bar's flank. Every wire is a polyline of short capped
cylinders, ray-cast exactly like the bars (``render_geometry.intersect_cylinders_camera``), only on the pixels
of each segment's projected bounding box.

A tie's look is drawn from the mat's seed and the crossing's index alone, so every view of one tied
crossing shows the same wire.
"""

from __future__ import annotations

import weakref
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.transforms import apply
from mocks.mat import Mat
from mocks.render_geometry import intersect_cylinders_camera
from mocks.render_rays import RayGrid, project_camera_points
from mocks.render_shading import GBuffer
from mocks.tof_artefacts import MATERIAL_TIE_WIRE
from vision.capture import CameraIntrinsics

WIRE_DIAMETER_MM = (1.2, 1.6)
PIGTAIL_LENGTH_MM = (10.0, 25.0)
PIGTAIL_ELEVATION_DEG = (5.0, 75.0)
ELLIPSE_SAMPLES = 48


@dataclass(frozen=True)
class TieWire:
    """One tie's wire as K straight pieces ``start_mm``/``end_mm`` (K, 3) of radius ``radius_mm``, mat
    frame; its surface: linear BGR ``albedo``, Blinn-Phong ``ks``/``shininess``, and ``gloss`` (how
    strongly it glints back at a co-axial illuminator, the ToF model's specular drop-out)."""

    crossing_index: int
    start_mm: NDArray[np.float64]
    end_mm: NDArray[np.float64]
    radius_mm: float
    albedo: tuple[float, float, float]
    ks: float
    shininess: float
    gloss: float
    galvanised: bool


def tie_wire(mat: Mat, crossing_index: int) -> TieWire:
    """The wire of a tie at crossing ``crossing_index`` of ``mat`` (deterministic per mat and crossing).

    Raises:
        IndexError: no such crossing.
    """
    c = mat.crossings[crossing_index]
    rng = np.random.default_rng([mat.spec.seed & 0xFFFFFFFF, crossing_index, 0x71E])
    upper, lower = mat.bars[c.upper_bar], mat.bars[c.lower_bar]
    r_u, r_l = upper.diameter_mm / 2, lower.diameter_mm / 2
    z_u, z_l = float(upper.start_mm[2]), float(lower.start_mm[2])
    a_u = upper.direction[:2] / np.linalg.norm(upper.direction[:2])
    a_l = lower.direction[:2] / np.linalg.norm(lower.direction[:2])
    diagonal = a_u + a_l if rng.random() < 0.5 else a_u - a_l
    turn = np.radians(rng.uniform(-8.0, 8.0))
    ct, st = np.cos(turn), np.sin(turn)
    b = np.array([ct * diagonal[0] - st * diagonal[1], st * diagonal[0] + ct * diagonal[1]])
    b /= np.linalg.norm(b)
    m = np.array([-b[1], b[0]])  # across the loop's plane
    r_w = 0.5 * rng.uniform(*WIRE_DIAMETER_MM)
    slack = rng.uniform(0.0, 1.0)
    sin_u = max(abs(float(b[0] * a_u[1] - b[1] * a_u[0])), 0.2)
    sin_l = max(abs(float(b[0] * a_l[1] - b[1] * a_l[0])), 0.2)
    grow = r_w + slack
    half_u, half_l = r_u / sin_u + grow, r_l / sin_l + grow
    phi = np.linspace(0.0, 2 * np.pi, ELLIPSE_SAMPLES, endpoint=False)
    ring = np.concatenate([np.stack([half_u * np.cos(phi), z_u + (r_u + grow) * np.sin(phi)], axis=1),
                           np.stack([half_l * np.cos(phi), z_l + (r_l + grow) * np.sin(phi)], axis=1)])
    hull = cv2.convexHull(ring.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    centre = np.asarray(c.tie_point_mm[:2], dtype=np.float64)
    turns = 1 if rng.random() < 0.55 else 2
    starts: list[NDArray[np.float64]] = []
    ends: list[NDArray[np.float64]] = []
    for k in range(turns):
        offset = (k - (turns - 1) / 2) * 2.1 * r_w
        pts = np.column_stack([centre[0] + hull[:, 0] * b[0] + offset * m[0],
                               centre[1] + hull[:, 0] * b[1] + offset * m[1], hull[:, 1]])
        starts.append(pts)
        ends.append(np.roll(pts, -1, axis=0))
    # The pigtail: rooted on the upper bar's flank, pointing out along the diagonal, bent up or down.
    side = 1.0 if rng.random() < 0.5 else -1.0
    s_root = side * rng.uniform(0.3, 0.85) * half_u
    z_root = z_u + (r_u + grow) * np.sqrt(max(1.0 - (s_root / half_u) ** 2, 0.0))
    root = np.array([centre[0] + s_root * b[0], centre[1] + s_root * b[1], z_root])
    azimuth = np.arctan2(side * b[1], side * b[0]) + np.radians(rng.uniform(-25.0, 25.0))
    elevation = np.radians(rng.uniform(*PIGTAIL_ELEVATION_DEG))
    axis = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    length = rng.uniform(*PIGTAIL_LENGTH_MM)
    pitch = rng.uniform(3.0, 6.0)
    t = np.arange(0.0, length + 1e-9, pitch / 8.0)
    phase0 = rng.uniform(0.0, 2 * np.pi)
    for strand in (0.0, np.pi):
        ang = 2 * np.pi * t / pitch + phase0 + strand
        pts = root + t[:, None] * axis + r_w * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
        starts.append(pts[:-1])
        ends.append(pts[1:])
    galvanised = bool(rng.random() < 0.35)
    if galvanised:
        grey = rng.uniform(0.22, 0.42)
        albedo = (grey * 1.03, grey, grey * 0.97)
        ks, shininess, gloss = 0.55, 60.0, float(rng.uniform(0.3, 0.8))
    else:
        dark = rng.uniform(0.025, 0.06)
        rust = rng.uniform(0.0, 0.6)  # black wire left out in the rain browns a little
        albedo = (dark * (1.0 - 0.3 * rust), dark * (1.0 + 0.1 * rust), dark * (1.0 + 0.6 * rust))
        ks, shininess, gloss = 0.25, 30.0, float(rng.uniform(0.0, 0.2))
    return TieWire(crossing_index, np.concatenate(starts), np.concatenate(ends), r_w,
                   (float(albedo[0]), float(albedo[1]), float(albedo[2])), ks, shininess, gloss, galvanised)


def tie_wires(mat: Mat, tied: Collection[int]) -> tuple[TieWire, ...]:
    """The wires of the tied crossings ``tied`` (indices into ``mat.crossings``).

    Raises:
        ValueError: an index that is not a crossing of the mat.
    """
    bad = [i for i in tied if not 0 <= int(i) < len(mat.crossings)]
    if bad:
        raise ValueError(f"tied crossings {sorted(bad)} are not crossings of this mat "
                         f"(it has {len(mat.crossings)})")
    made = _made_wires(mat)
    wires = []
    for i in sorted({int(i) for i in tied}):
        if i not in made:
            made[i] = tie_wire(mat, i)
        wires.append(made[i])
    return tuple(wires)


_MADE: dict[int, dict[int, TieWire]] = {}


def _made_wires(mat: Mat) -> dict[int, TieWire]:
    """The wires already made for ``mat``, by crossing: a mat is immutable and every view of it shows the
    same wire, which takes about half a millisecond to make. Kept until the mat is garbage-collected."""
    key = id(mat)
    made = _MADE.get(key)
    if made is None:
        made = _MADE[key] = {}
        weakref.finalize(mat, _MADE.pop, key, None)
    return made


def ties_in_view(mat: Mat, tied: Collection[int], T_camera_mat: NDArray[np.float64],
                 intrinsics: CameraIntrinsics, margin_mm: float = 80.0) -> tuple[int, ...]:
    """The crossings of ``tied`` whose wire may show in the view: the tie point in front of the camera
    and projecting within ``margin_mm`` (at its depth) of the image (a wire reaches less far than that
    from its crossing). A mat may have thousands of crossings; a view shows a few hundred.

    Raises:
        ValueError: an index that is not a crossing of the mat.
    """
    wanted = sorted({int(i) for i in tied})
    bad = [i for i in wanted if not 0 <= i < len(mat.crossings)]
    if bad:
        raise ValueError(f"tied crossings {bad} are not crossings of this mat (it has {len(mat.crossings)})")
    if not wanted:
        return ()
    cam = apply(T_camera_mat, np.array([mat.crossings[i].tie_point_mm for i in wanted]))
    pix, front = project_camera_points(cam, intrinsics)
    pad = margin_mm * max(intrinsics.fx, intrinsics.fy) / np.maximum(cam[:, 2], 1.0)
    inside = front & (pix[:, 0] > -pad) & (pix[:, 0] < intrinsics.width + pad) & (pix[:, 1] > -pad) & (
        pix[:, 1] < intrinsics.height + pad)
    return tuple(i for i, ok in zip(wanted, inside, strict=True) if ok)


def cast_tie_wires(wires: tuple[TieWire, ...], T_camera_mat: NDArray[np.float64], intrinsics: CameraIntrinsics,
                   grid: RayGrid, gbuf: GBuffer) -> None:
    """Ray-cast the wires into ``gbuf`` where they are nearer than what it holds (in place).

    Each piece is tested on the pixels of its projected end points' bounding box, grown by its
    apparent radius and a margin for the lens's curvature over a piece a few millimetres long."""
    if not wires:
        return
    start = np.concatenate([w.start_mm for w in wires])
    end = np.concatenate([w.end_mm for w in wires])
    owner = np.repeat(np.arange(len(wires)), [len(w.start_mm) for w in wires])
    radius = np.array([w.radius_mm for w in wires])[owner]
    k = len(start)
    cam = apply(T_camera_mat, np.concatenate([start, end]))
    pix, front = project_camera_points(cam, intrinsics, grid.max_radius)
    z_near = np.minimum(cam[:k, 2], cam[k:, 2])
    ok = front[:k] & front[k:]
    pad = radius * max(intrinsics.fx, intrinsics.fy) / np.maximum(z_near, 1.0) + 2.0
    lo = np.floor(np.minimum(pix[:k], pix[k:]) - pad[:, None]).astype(np.int64)
    hi = np.ceil(np.maximum(pix[:k], pix[k:]) + pad[:, None]).astype(np.int64)
    w, h = intrinsics.width, intrinsics.height
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    nx, ny = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    ok &= (nx > 0) & (ny > 0)
    seg = np.flatnonzero(ok)
    if seg.size == 0:
        return
    which, idx = _box_pixels(seg, lo, nx, ny, w)
    # A piece can't come nearer than its nearest end's depth less its radius: skip pixels already nearer.
    reachable = np.flatnonzero(gbuf.depth[idx] > (z_near - radius)[which])
    idx, which = idx[reachable], which[reachable]
    t, normal, _ = intersect_cylinders_camera(gbuf.origin, T_camera_mat[:3, :3].T, np.take(grid.x, idx),
                                              np.take(grid.y, idx), which, start, end, radius)
    hit = np.isfinite(t) & (t < gbuf.depth[idx])
    if not np.any(hit):
        return
    idx, t, normal, which = idx[hit], t[hit], normal[hit], which[hit]
    order = np.lexsort((t, idx))  # nearest piece first within each pixel
    idx, t, normal, which = idx[order], t[order], normal[order], which[order]
    first = np.r_[True, idx[1:] != idx[:-1]]
    idx, t, normal, which = idx[first], t[first], normal[first], which[first]
    own = owner[which]
    albedo = np.take(np.array([wire.albedo for wire in wires], np.float32), own, axis=0)

    def per_wire(values: list[float], dtype: type[np.generic]) -> NDArray[Any]:
        return np.take(np.array(values, dtype), own)

    gbuf.write(idx, t, normal, albedo, per_wire([wire.ks for wire in wires], np.float32),
               per_wire([wire.shininess for wire in wires], np.float32),
               per_wire([wire.gloss for wire in wires], np.float32), MATERIAL_TIE_WIRE,
               per_wire([wire.crossing_index for wire in wires], np.int32))


def _box_pixels(seg: NDArray[np.intp], lo: NDArray[np.int64], nx: NDArray[np.int64], ny: NDArray[np.int64],
                width: int) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
    """Every pixel of the boxes ``seg`` (corner ``lo``, ``nx`` by ``ny`` pixels): (box, flat pixel index) pairs.

    Built a row at a time (a box's rows are runs of consecutive flat indices), so no per-pixel division.
    """
    rows_of = ny[seg]
    row_box = np.repeat(seg, rows_of)
    row_in_box = np.arange(len(row_box)) - np.repeat(np.cumsum(rows_of) - rows_of, rows_of)
    row_start = (lo[row_box, 1] + row_in_box) * width + lo[row_box, 0]
    row_len = nx[row_box]
    which = np.repeat(row_box, row_len)
    offset = np.arange(len(which)) - np.repeat(np.cumsum(row_len) - row_len, row_len)
    return which, np.repeat(row_start, row_len) + offset
