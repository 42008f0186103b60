"""Stage 5 of the seed: merge near-parallel, nearby segments by bidirectional projection.

Two segments merge when their directions differ by less than ``max_angle_deg`` and each one's end
points lie within ``max_offset_px`` of the other's line (projection both ways), and the gap between
them along the line is under ``max_gap_px``. The merged segment spans the extreme projections of all
four end points onto the longer segment's line.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def _dir(seg: NDArray[np.float64]) -> NDArray[np.float64]:
    d = seg[2:] - seg[:2]
    return d / max(float(np.linalg.norm(d)), 1e-12)


def _offsets(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Largest distance of b's end points from a's line."""
    d = _dir(a)
    n = np.array([-d[1], d[0]])
    return float(max(abs((b[:2] - a[:2]) @ n), abs((b[2:] - a[:2]) @ n)))


def can_merge(a: NDArray[np.float64], b: NDArray[np.float64], max_angle_deg: float, max_offset_px: float,
              max_gap_px: float) -> bool:
    if abs(float(_dir(a) @ _dir(b))) < np.cos(np.radians(max_angle_deg)):
        return False
    if _offsets(a, b) > max_offset_px or _offsets(b, a) > max_offset_px:
        return False
    d = _dir(a)
    ta = sorted([0.0, float((a[2:] - a[:2]) @ d)])
    tb = sorted([float((b[:2] - a[:2]) @ d), float((b[2:] - a[:2]) @ d)])
    gap = max(tb[0] - ta[1], ta[0] - tb[1])
    return gap <= max_gap_px


def merge_two(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    base = a if np.linalg.norm(a[2:] - a[:2]) >= np.linalg.norm(b[2:] - b[:2]) else b
    d = _dir(base)
    # Line through the length-weighted centre of both, along the longer one's direction.
    la, lb = np.linalg.norm(a[2:] - a[:2]), np.linalg.norm(b[2:] - b[:2])
    centre = (la * (a[:2] + a[2:]) / 2 + lb * (b[:2] + b[2:]) / 2) / max(float(la + lb), 1e-12)
    pts = np.array([a[:2], a[2:], b[:2], b[2:]])
    t = (pts - centre) @ d
    return np.concatenate([centre + t.min() * d, centre + t.max() * d])


def _mergeable(segs: NDArray[np.float64], max_angle_deg: float, max_offset_px: float,
               max_gap_px: float) -> NDArray[np.bool_]:
    """(N, N) pairwise can_merge, vectorised."""
    a, b = segs[:, :2], segs[:, 2:]
    d = b - a
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    parallel = np.abs(d @ d.T) >= np.cos(np.radians(max_angle_deg))
    # off[i, j]: largest distance of j's end points from i's line.
    off_a = np.abs(np.einsum("ik,ijk->ij", n, a[None, :, :] - a[:, None, :]))
    off_b = np.abs(np.einsum("ik,ijk->ij", n, b[None, :, :] - a[:, None, :]))
    off = np.maximum(off_a, off_b)
    near = (off <= max_offset_px) & (max_offset_px >= off.T)
    ta0 = np.zeros(len(segs))
    ta1 = np.einsum("ik,ik->i", b - a, d)
    tb0 = np.einsum("ik,ijk->ij", d, a[None, :, :] - a[:, None, :])
    tb1 = np.einsum("ik,ijk->ij", d, b[None, :, :] - a[:, None, :])
    lo_b, hi_b = np.minimum(tb0, tb1), np.maximum(tb0, tb1)
    gap = np.maximum(lo_b - ta1[:, None], ta0[:, None] - hi_b)
    ok = parallel & near & (gap <= max_gap_px) & (max_gap_px >= gap.T)
    np.fill_diagonal(ok, False)
    return ok


def _root(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def merge_segments(segments: NDArray[np.float64], max_angle_deg: float = 3.0, max_offset_px: float = 4.0,
                   max_gap_px: float = 60.0) -> NDArray[np.float64]:
    """Merge until no pair qualifies. (N, 4) in, (M, 4) out, M <= N.

    Each pass groups all qualifying pairs (union-find) and merges every group into one segment.
    """
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    while len(segs) > 1:
        ok = _mergeable(segs, max_angle_deg, max_offset_px, max_gap_px)
        if not ok.any():
            break
        parent = list(range(len(segs)))
        for i, j in zip(*np.nonzero(np.triu(ok)), strict=True):
            parent[_root(parent, int(j))] = _root(parent, int(i))
        groups: dict[int, list[int]] = {}
        for i in range(len(segs)):
            groups.setdefault(_root(parent, i), []).append(i)
        merged = []
        for members in groups.values():
            members.sort(key=lambda k: -float(np.linalg.norm(segs[k, 2:] - segs[k, :2])))
            cur = segs[members[0]]
            for k in members[1:]:
                cur = merge_two(cur, segs[k])
            merged.append(cur)
        segs = np.array(merged).reshape(-1, 4)
    return segs
