"""Exact ray intersections with the sim's primitives: finite cylinders (bars), boxes, the formwork plane.

All functions are vectorised over rays. Rays are ``origin + t * directions`` in one frame (the mat
frame in the renderer); ``t`` is returned as NaN where a ray misses. With camera rays scaled to z = 1 in
the camera frame, ``t`` is the z-depth in millimetres. Normals are unit, in the same frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mocks.render_arrays import put_rows
from mocks.render_rays import rotate_rows


def intersect_cylinders(
    origin: NDArray[np.float64], directions: NDArray[np.floating], which: NDArray[np.integer],
    starts: NDArray[np.float64], ends: NDArray[np.float64], radii: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """First hit of each ray (one shared ``origin``) with capped cylinder ``which[i]`` of a table.

    The table holds K cylinders: axis ``starts``/``ends`` (K, 3) and ``radii`` (K,). For a shared origin
    the side equation |M (w + t d)|^2 = r^2, with M the projector across the axis and w = origin - start,
    is the quadratic  (d.M.d) t^2 + 2 (M w).d t + (w.M.w - r^2) = 0, so each ray needs only a per-cylinder
    symmetric 3x3 form and vector; no per-ray 3-vector temporaries. End caps are tried only for rays
    that meet the infinite cylinder outside the finite one (the only way a cap can be hit first).

    Returns:
        t (N,) NaN on a miss; unit normals (N, 3), NaN on a miss; axial position of the hit (N,), mm.
    """
    starts = np.asarray(starts, dtype=np.float64)
    axis = np.asarray(ends, dtype=np.float64) - starts
    length = np.linalg.norm(axis, axis=1)
    a = axis / length[:, None]
    M = np.eye(3)[None] - a[:, :, None] * a[:, None, :]  # (K, 3, 3)
    w = np.asarray(origin, dtype=np.float64)[None, :] - starts
    Mw = np.einsum("kij,kj->ki", M, w)
    qc_k = np.einsum("ki,ki->k", w, Mw) - np.asarray(radii, dtype=np.float64) ** 2
    wa_k = np.einsum("ki,ki->k", w, a)

    d = np.asarray(directions, dtype=np.float64)
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    Mk = M[which]
    qa = (Mk[:, 0, 0] * dx * dx + Mk[:, 1, 1] * dy * dy + Mk[:, 2, 2] * dz * dz
          + 2.0 * (Mk[:, 0, 1] * dx * dy + Mk[:, 0, 2] * dx * dz + Mk[:, 1, 2] * dy * dz))
    Mwk = Mw[which]
    half_b = Mwk[:, 0] * dx + Mwk[:, 1] * dy + Mwk[:, 2] * dz
    qc = qc_k[which]
    ak = a[which]
    da = ak[:, 0] * dx + ak[:, 1] * dy + ak[:, 2] * dz
    disc = half_b * half_b - qa * qc
    meets = (disc >= 0.0) & (qa > 1e-15)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-half_b - np.sqrt(np.where(meets, disc, 0.0))) / np.where(meets, qa, 1.0)
    s_hit = wa_k[which] + t * da
    side = meets & (t > 0.0) & (s_hit >= 0.0) & (s_hit <= length[which])
    t = np.where(side, t, np.nan)
    s_hit = np.where(side, s_hit, np.nan)

    caps = np.flatnonzero(meets & ~side)
    if len(caps):
        tc, sc, nc = _caps(origin, d[caps], which[caps], starts, a, length, np.asarray(radii, dtype=np.float64))
        t[caps], s_hit[caps] = tc, sc
    else:
        nc = np.zeros((0, 3))
    hit = np.isfinite(t)
    normal = np.full(d.shape, np.nan)
    rows = np.flatnonzero(hit & side)
    p = np.asarray(origin, dtype=np.float64) + t[rows, None] * d[rows] - starts[which[rows]]
    radial = p - np.einsum("ij,ij->i", p, a[which[rows]])[:, None] * a[which[rows]]
    normal[rows] = radial / np.linalg.norm(radial, axis=1, keepdims=True)
    if len(caps):
        normal[caps] = nc
    return t, normal, s_hit


def intersect_cylinders_camera(
    origin: NDArray[np.float64], R: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64],
    which: NDArray[np.integer], starts: NDArray[np.float64], ends: NDArray[np.float64],
    radii: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``intersect_cylinders`` for camera rays given by their normalised image coordinates.

    Ray i is ``origin + t R (x_i, y_i, 1)``: ``R`` rotates the camera frame into the table's frame, so t is
    the camera z-depth. Every per-ray quantity of the side equation is then a polynomial in (x, y) whose
    coefficients are per cylinder: d.M.d = (x, y, 1) R^T M R (x, y, 1)^T, (M w).d and a.d are linear, and
    the radial vector at the hit, M (w + t d), is Mw + t (M R)(x, y, 1). Evaluating those (float64, one
    small table gather per coefficient) is several times cheaper than rotating, gathering and
    contracting per-ray 3-vectors, and needs no rotated direction per pixel. The end caps reuse the same
    terms: at parameter t a ray is qa t^2 + 2 half_b t + qc (squared distance from the axis less r^2).

    Returns:
        as ``intersect_cylinders``: t (N,) NaN on a miss; unit normals (N, 3) in the table's frame, NaN on
        a miss; axial position of the hit (N,), mm.
    """
    origin = np.asarray(origin, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    starts = np.asarray(starts, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    axis = np.asarray(ends, dtype=np.float64) - starts
    length = np.linalg.norm(axis, axis=1)
    a = axis / length[:, None]
    M = np.eye(3)[None] - a[:, :, None] * a[:, None, :]  # (K, 3, 3) projector across each axis
    w = origin[None, :] - starts
    Mw = np.einsum("kij,kj->ki", M, w)
    MR = M @ R  # radial part of a unit step along (x, y, 1)
    G = np.einsum("ji,kjl->kil", R, MR)  # R^T M R: the quadratic form of d.M.d in (x, y, 1)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    cyl: NDArray[np.intp] = np.asarray(which, dtype=np.intp)  # take() converts other index dtypes on every call

    qa = _lin(np.column_stack([G[:, 0, 0], 2.0 * G[:, 0, 1], 2.0 * G[:, 0, 2]]), cyl, x, y) * x
    qa += (np.take(G[:, 1, 1], cyl) * y + np.take(2.0 * G[:, 1, 2], cyl)) * y
    qa += np.take(G[:, 2, 2], cyl)
    half_b = _lin(Mw @ R, cyl, x, y)  # (M w).d = (R^T M w).(x, y, 1)
    qc = np.take(np.einsum("ki,ki->k", w, Mw) - radii ** 2, cyl)
    disc = half_b * half_b - qa * qc
    meets = (disc >= 0.0) & (qa > 1e-15)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-half_b - np.sqrt(np.where(meets, disc, 0.0))) / np.where(meets, qa, 1.0)
    da = _lin(a @ R, cyl, x, y)  # a.d
    wa = np.take(np.einsum("ki,ki->k", w, a), cyl)
    lengths = np.take(length, cyl)
    s_hit = wa + t * da
    side = meets & (t > 0.0) & (s_hit >= 0.0) & (s_hit <= lengths)
    t[~side] = np.nan
    s_hit[~side] = np.nan

    normal = np.full((len(t), 3), np.nan)
    rows = np.flatnonzero(side)
    wr, tr, xr, yr = cyl[rows], t[rows], x[rows], y[rows]
    radial = [np.take(Mw[:, i], wr) + tr * _lin(MR[:, i, :], wr, xr, yr) for i in range(3)]
    inv_norm = 1.0 / np.sqrt(radial[0] * radial[0] + radial[1] * radial[1] + radial[2] * radial[2])
    put_rows(normal, rows, np.stack([r * inv_norm for r in radial], axis=1))

    caps = np.flatnonzero(meets & ~side)
    if len(caps):
        t[caps], s_hit[caps], sign = _cap_hits(qa[caps], half_b[caps], qc[caps], wa[caps], da[caps], lengths[caps])
        on_cap = np.flatnonzero(sign != 0)
        put_rows(normal, caps[on_cap], sign[on_cap, None] * a[cyl[caps[on_cap]]])
    return t, normal, s_hit


def _lin(coef: NDArray[np.float64], which: NDArray[np.intp], x: NDArray[np.float64],
         y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per ray: coef[which] . (x, y, 1) for a (K, 3) table."""
    return np.take(coef[:, 0], which) * x + np.take(coef[:, 1], which) * y + np.take(coef[:, 2], which)


def _cap_hits(qa: NDArray[np.float64], half_b: NDArray[np.float64], qc: NDArray[np.float64],
              wa: NDArray[np.float64], da: NDArray[np.float64],
              length: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Nearest hit with either end disc, from each ray's side-equation terms (see ``intersect_cylinders_camera``).

    The axial position along a ray is wa + t da, so it crosses the cap plane s at t = (s - wa) / da, and is
    on the disc there when qa t^2 + 2 half_b t + qc <= 0.

    Returns:
        t, axial position (0 or the length), and the sign of the outward normal along the axis (-1 at the
        start cap, +1 at the end, 0 where neither is hit; t and s are NaN there).
    """
    usable = np.abs(da) > 1e-12
    safe = np.where(usable, da, 1e-12)
    best_t = np.full(len(qa), np.nan)
    best_s = np.full(len(qa), np.nan)
    best_sign = np.zeros(len(qa))
    for s_plane, sign in ((np.zeros_like(length), -1.0), (length, 1.0)):
        tc = (s_plane - wa) / safe
        on = (qa * tc * tc + 2.0 * half_b * tc + qc <= 0.0) & (tc > 0.0) & usable
        better = on & ~(best_t <= tc)
        best_t = np.where(better, tc, best_t)
        best_s = np.where(better, s_plane, best_s)
        best_sign = np.where(better, sign, best_sign)
    return best_t, best_s, best_sign


def _caps(origin: NDArray[np.float64], d: NDArray[np.float64], which: NDArray[np.integer],
          starts: NDArray[np.float64], a: NDArray[np.float64], length: NDArray[np.float64],
          radii: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Hits with the flat end discs of cylinders ``which`` (NaN where none)."""
    ak, sk, lk, rk = a[which], starts[which], length[which], radii[which]
    w = origin - sk
    da = np.einsum("ij,ij->i", d, ak)
    wa = np.einsum("ij,ij->i", w, ak)
    safe = np.where(np.abs(da) > 1e-12, da, 1e-12)
    best_t = np.full(len(d), np.nan)
    best_s = np.full(len(d), np.nan)
    best_n = np.full(d.shape, np.nan)
    for s_plane, sign in ((np.zeros_like(lk), -1.0), (lk, 1.0)):
        tc = (s_plane - wa) / safe
        p = w + tc[:, None] * d
        radial = p - np.einsum("ij,ij->i", p, ak)[:, None] * ak
        on = (np.einsum("ij,ij->i", radial, radial) <= rk * rk) & (tc > 0.0) & (np.abs(da) > 1e-12)
        better = on & ~(best_t <= tc)
        best_t = np.where(better, tc, best_t)
        best_s = np.where(better, s_plane, best_s)
        best_n = np.where(better[:, None], sign * ak, best_n)
    return best_t, best_s, best_n


def intersect_cylinder(
    origin: NDArray[np.float64], directions: NDArray[np.float64], start: NDArray[np.float64],
    end: NDArray[np.float64], radius: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """First hit of each ray with one capped cylinder (see ``intersect_cylinders``)."""
    which = np.zeros(len(directions), np.intp)
    return intersect_cylinders(origin, directions, which, np.atleast_2d(start), np.atleast_2d(end),
                               np.array([radius], dtype=np.float64))


def intersect_box(
    origin: NDArray[np.float64], directions: NDArray[np.floating], centre_base: NDArray[np.float64],
    size: tuple[float, float, float], yaw_rad: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """First hit of each ray with a box standing on ``centre_base`` (centre of its bottom face), yawed.

    Returns:
        t (N,), NaN on a miss; unit outward normals (N, 3).
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # box -> frame
    centre = np.asarray(centre_base, dtype=np.float64) + np.array([0.0, 0.0, size[2] / 2])
    o = (np.asarray(origin, dtype=np.float64) - centre) @ R  # frame -> box (R^T applied on the right)
    d = rotate_rows(np.asarray(directions, dtype=np.float64), R.T)
    half = np.asarray(size, dtype=np.float64) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) > 1e-15, d, 1e-15)
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    t_enter = t_near.max(axis=1)
    t_exit = t_far.min(axis=1)
    axis = t_near.argmax(axis=1)
    hit = (t_enter <= t_exit) & (t_enter > 0.0)
    t = np.where(hit, t_enter, np.nan)
    n_local = np.zeros_like(d)
    rows = np.arange(len(d))
    n_local[rows, axis] = -np.sign(d[rows, axis])
    normal = np.asarray(rotate_rows(n_local, R), dtype=np.float64)
    return t, normal


def intersect_box_camera(
    origin: NDArray[np.float64], R: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64],
    centre_base: NDArray[np.float64], size: tuple[float, float, float], yaw_rad: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``intersect_box`` for camera rays ``origin + t R (x, y, 1)`` (see ``intersect_cylinders_camera``).

    In the box's frame each ray's direction component k is linear in (x, y), so the slab test runs on
    three contiguous per-axis arrays instead of (N, 3) rows.

    Returns:
        t (N,), NaN on a miss; unit outward normals (N, 3) in the frame of ``origin``.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    Rb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # box -> frame
    centre = np.asarray(centre_base, dtype=np.float64) + np.array([0.0, 0.0, size[2] / 2])
    o = Rb.T @ (np.asarray(origin, dtype=np.float64) - centre)
    B = Rb.T @ np.asarray(R, dtype=np.float64)  # camera (x, y, 1) -> direction in the box frame
    t_enter = np.full(len(x), -np.inf)
    t_exit = np.full(len(x), np.inf)
    axis = np.zeros(len(x), np.intp)
    entering_d = np.zeros(len(x))
    for k in range(3):
        d = B[k, 0] * x + B[k, 1] * y + B[k, 2]
        inv = 1.0 / np.where(np.abs(d) > 1e-15, d, 1e-15)
        t1 = (-size[k] / 2 - o[k]) * inv
        t2 = (size[k] / 2 - o[k]) * inv
        near = np.minimum(t1, t2)
        later = near > t_enter  # strictly: the first of equal entries names the face, as argmax does
        t_enter = np.where(later, near, t_enter)
        axis[later] = k
        entering_d = np.where(later, d, entering_d)
        np.minimum(t_exit, np.maximum(t1, t2), out=t_exit)
    hit = (t_enter <= t_exit) & (t_enter > 0.0)
    t = np.where(hit, t_enter, np.nan)
    normal = np.take(Rb.T, axis, axis=0) * -np.sign(entering_d)[:, None]
    return t, normal


def intersect_plane_z0(
    origin: NDArray[np.float64], directions: NDArray[np.floating]
) -> NDArray[np.float64]:
    """Ray parameter of the hit with the plane z = 0 (the formwork), NaN if it points away."""
    dz = directions[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[2] / dz
    return np.where((dz * np.sign(origin[2]) < -1e-12) & (t > 0), t, np.nan)
