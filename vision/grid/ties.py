"""Tied or untied: is the wire of an earlier tie on a crossing?

A tie is annealed wire, 1.2-1.6 mm thick, wrapped diagonally round the two bars and twisted into a
pigtail 10-25 mm long that sticks out from a corner of the crossing, bent anywhere from nearly flat to
nearly upright; the wire is black annealed steel or galvanised. Two kinds of evidence, each measured as
an area (mm^2) around the crossing against what the crossing's two fitted bars alone would show:

- **Depth**: samples standing clear of the fitted cylinders (nearer than their surface, or beside them
  at the top mat's height) by more than the noise, away from silhouettes (where a ToF camera's flying
  pixels lie). A pigtail, and the wire going down past the bars at the corners, give tens of mm^2; the
  wrap on the bars is a millimetre proud of them and mostly below the noise.
- **Colour**: bar samples whose colour departs from that bar's own appearance elsewhere along it, at
  the same place across it (shading, highlights and rust vary across a bar far more than along it):
  darker, or greyer, than the bar there. Black and galvanised wire are both greyer than rust;
  black wire is darker than any finish of bar; galvanised wire on a grey bar differs in neither and
  is left to depth. The bar's own rate of such samples is subtracted.

What must not happen is a missed tie reported done, so evidence that could be something else leaves a
crossing untied with a low confidence: clutter beside the crossing (extra material standing higher
than a pigtail can, or far more of it than a tie has), too little of the crossing seen.

Frames: camera frame (OpenCV), mm; pixels of the distorted image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vision.camera_model import block_grid, distort_normalised
from vision.capture import CameraIntrinsics
from vision.grid.bar_axis import BarAxes, BarLines
from vision.grid.stats import grouped_median
from vision.grid.top_layer import TopLayer

PIGTAIL_MM = 25.0
"""The longest pigtail."""
REACH_MM = 15.0
"""How far past the crossing's corner the neighbourhood looks: most of a pigtail (and the
neighbourhood's area is what this stage costs)."""
DEPTH_SAMPLE_MM = 2.0
"""Depth samples about this far apart on the top layer (a pigtail is two 1.2-1.6 mm wires twisted)."""
CLEAR_MM = 3.0
"""Material counts as extra when it stands at least this far (and 3 sigma of the noise) clear of the
fitted bars: a wrapped wire adds 1.2-1.6 mm; the fit is good to a fraction of a millimetre."""
EDGE_PX = 1.5
"""Samples within this many pixels of a fitted bar's silhouette are left out: a ToF pixel straddling
a bar's edge mixes the bar's depth and the background's (a flying pixel)."""
TALL_MM = 35.0
"""Extra material higher than this above the bars' tops is not wire (a pigtail stands at most 25 mm)."""
CROSS_BINS = 8
"""Bins across a bar for its appearance profile."""
PROFILE_ALONG = 48
"""Reference positions sampled along each bar (away from its crossings)."""
Z_COLOUR = 3.5
"""A sample departs from its bar's appearance beyond this many robust sigmas."""
DIAGONAL_DEG = 12.0
DIAGONAL_STEPS = 2
"""Departures within this angle of a diagonal, seen from the crossing's middle, may be the wrap (a tie
is wrapped along a diagonal, turned by a few degrees; the two bars' directions are fitted to a
fraction of a degree)."""
MIN_RATE = 0.005
"""The least rate of departing samples assumed for any bar (rust and ribs have heavy tails)."""


@dataclass(frozen=True)
class TieEvidence:
    """Per crossing (arrays of length K), areas in mm^2.

    ``depth_mm2``: samples clear of the fitted bars (see module docstring).
    ``tall_mm2``: those standing higher than TALL_MM above the bars' tops (clutter, not wire).
    ``colour_mm2``: bar samples departing from their bar's appearance, beyond the bar's own rate.
    ``bar_mm2``: the bar area the colour test looked at (0 without colour).
    ``seen``: share of the samples that returned depth, in [0, 1].
    ``resolution_mm``: the image's pixel at the crossing, mm.
    """

    depth_mm2: NDArray[np.float64]
    tall_mm2: NDArray[np.float64]
    colour_mm2: NDArray[np.float64]
    bar_mm2: NDArray[np.float64]
    seen: NDArray[np.float64]
    resolution_mm: NDArray[np.float64]


def tie_evidence(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, plane: TopLayer, axes: BarAxes,
                 iu: NDArray[np.int64], il: NDArray[np.int64], tie: NDArray[np.float64],
                 noise_mm: float, rgb: NDArray[np.uint8] | None = None) -> TieEvidence:
    """The evidence of a tie at each crossing (upper bar ``iu``, lower bar ``il`` of ``axes``, tie
    points ``tie`` (K, 3)), from the full-resolution ``depth`` (uint16 mm, 0 = no return) and, when
    given, the registered ``rgb`` (BGR uint8).

    The neighbourhood of a crossing reaches a pigtail's length past its corner, but stops short of the
    neighbouring bars of either family, so only the crossing's own two bars need modelling."""
    k = len(iu)
    if k == 0:
        z0 = np.zeros(0)
        return TieEvidence(z0, z0, z0, z0, z0, z0)
    f = float(intrinsics.fx)
    r = 0.5 * axes.diameter_mm
    r_max = np.maximum(r[iu], r[il])
    clear = _clear_radius(axes, iu, il, tie, plane)
    reach = np.maximum(np.minimum(1.2 * r_max + REACH_MM, clear - 1.0), 1.2 * r_max)
    px_mm = np.maximum(tie[:, 2], 1.0) / f
    s = _samples(intrinsics, tie, reach, px_mm, DEPTH_SAMPLE_MM)
    zs = depth[s.v, s.u].astype(np.float64)
    valid = zs > 0
    n_s = s.u.size
    model = np.full(n_s, np.inf)
    which = np.full(n_s, -1)
    across = np.zeros(n_s)
    edge = np.zeros((2, n_s), bool)
    gap = np.full(n_s, np.inf)
    ray2 = np.einsum("ij,ij->i", s.ray, s.ray)
    edge_mm = (EDGE_PX * px_mm)[s.owner]
    for j, bars in enumerate((iu, il)):
        hit_t, d_min, side, dist = _against_cylinder(s.ray, ray2, zs, s.owner, axes.axis_point[bars],
                                                     axes.axis_direction[bars], r[bars])
        nearer = hit_t < model
        which = np.where(nearer, j, which)
        across = np.where(nearer, side, across)
        model = np.minimum(model, hit_t)
        edge[j] = np.abs(d_min - r[bars][s.owner]) < edge_mm
        gap = np.minimum(gap, dist)
    height = zs * (s.ray @ plane.normal) - plane.offset_mm  # above the upper bars' tops
    # A pigtail rises from the upper bar's flank, above its axis; a pixel mixing a bar's edge with what
    # lies behind it lies below that bar's axis.
    lowest = -r[iu][s.owner]
    threshold = max(CLEAR_MM, 3.0 * noise_mm)
    on_bar = np.isfinite(model)
    # On a bar: nearer than its surface (a ToF pixel mixing a bar's edge with what is behind lies
    # farther, never nearer). Beside the bars: clear of both, at the top mat's height, and not at a
    # silhouette (where such mixed pixels do lie).
    # The fit places a bar to a fraction of a pixel: towards its silhouette, where its surface falls away
    # steeply, that is millimetres of depth.
    q = np.minimum(np.abs(across), 0.999)
    slack = threshold + 0.7 * px_mm[s.owner] * q / np.sqrt(1.0 - q * q)
    at_edge = edge[0] | edge[1]
    # On the lower bar beside the upper one's silhouette, a mixed pixel lies between the two: nearer than
    # the lower bar. (Under the upper bar, the lower one's silhouette is hidden: no depth edge there.)
    behind_edge = (which == 1) & edge[0]
    # Either way the point must lie clear of both fitted cylinders: a bar's own pixels, where the fit of
    # a thin bar is a little narrow, are not taken for something on the other.
    extra = valid & (gap > threshold) & np.where(on_bar, ~behind_edge & (model - zs > slack),
                                                 ~at_edge & (height > lowest))
    area = (px_mm * np.maximum(1, np.rint(DEPTH_SAMPLE_MM / px_mm)))[s.owner] ** 2
    # (Noise tails beyond 3 sigma give a sample or two in every neighbourhood.)
    depth_mm2 = _beyond_chance(np.bincount(s.owner, extra, k), 0.0015 * np.bincount(s.owner, valid & on_bar, k), area,
                               s.owner, k)
    tall_mm2 = np.asarray(np.bincount(s.owner, (extra & (height > TALL_MM)) * area, k), dtype=np.float64)
    seen = np.bincount(s.owner, valid, k) / np.maximum(np.bincount(s.owner, minlength=k), 1)
    colour_mm2, bar_mm2 = np.zeros(k), np.zeros(k)
    if rgb is not None:
        colour_mm2, bar_mm2 = _colour(rgb, depth, intrinsics, axes, iu, il, tie, reach, px_mm, threshold)
    return TieEvidence(depth_mm2, tall_mm2, colour_mm2, bar_mm2, seen, px_mm)


@dataclass(frozen=True)
class _Samples:
    """Pixels (u, v) around each crossing (``owner``), their normalised rays (N, 3) with z = 1."""

    owner: NDArray[np.int64]
    u: NDArray[np.int64]
    v: NDArray[np.int64]
    ray: NDArray[np.float64]


def _samples(intrinsics: CameraIntrinsics, tie: NDArray[np.float64], reach: NDArray[np.float64],
             px_mm: NDArray[np.float64], spacing_mm: float) -> _Samples:
    """A disc of pixels of radius ``reach`` (mm) round each tie pixel, ``spacing_mm`` apart or every
    pixel."""
    k = len(tie)
    stride = np.maximum(1, np.rint(spacing_mm / px_mm)).astype(np.int64)
    rad = np.ceil(reach / px_mm).astype(np.int64)
    n_side = 2 * (rad // stride) + 1
    counts = n_side * n_side
    owner = np.repeat(np.arange(k), counts)
    local = np.arange(owner.size) - np.repeat(np.cumsum(counts) - counts, counts)
    half = (n_side // 2)[owner]
    du = (local % n_side[owner] - half) * stride[owner]
    dv = (local // n_side[owner] - half) * stride[owner]
    tie_uv = distort_normalised(tie[:, :2] / tie[:, 2:3], intrinsics)
    u = np.rint(tie_uv[owner, 0]).astype(np.int64) + du
    v = np.rint(tie_uv[owner, 1]).astype(np.int64) + dv
    keep = (du * du + dv * dv <= rad[owner] ** 2) & (u >= 0) & (u < intrinsics.width) & (v >= 0) & (
        v < intrinsics.height)
    owner, u, v = owner[keep], u[keep], v[keep]
    gx, gy = block_grid(intrinsics, 1)  # pixel centres at step 1; built by vision.api.prepare_camera
    ray = np.stack([gx[v, u], gy[v, u], np.ones(u.size, np.float32)], axis=1).astype(np.float64)
    return _Samples(owner, u, v, ray)


def _against_cylinder(ray: NDArray[np.float64], ray2: NDArray[np.float64], z: NDArray[np.float64],
                      owner: NDArray[np.int64], A: NDArray[np.float64], a: NDArray[np.float64],
                      rho: NDArray[np.float64]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per ray (rows of ``ray``, z = 1; ``ray2`` their squared lengths) against the cylinder of its
    ``owner`` (axis point A, unit direction a, radius rho: one row per owner): the z-depth where it enters
    the cylinder (inf on a miss), its closest approach to the axis, which side of the axis it passes as a
    fraction of the radius (signed: +-1 at the silhouettes), and how far the point at depth ``z`` on it
    lies outside the cylinder (mm, negative inside).

    With A split into its part along the axis and the perpendicular from the camera to the axis line,
    every per-ray quantity comes from three dot products."""
    A_par = np.einsum("ij,ij->i", A, a)
    A_perp = A - A_par[:, None] * a
    aa = np.einsum("ij,ij->i", A_perp, A_perp)
    m = np.cross(a, A_perp)  # normal of the plane through the camera and the axis
    # (In float64: a ray's distance from an axis a metre away is a difference of squares of a metre.)
    ra = np.einsum("ij,ij->i", ray, a[owner])
    rA = np.einsum("ij,ij->i", ray, A_perp[owner])
    sm = np.einsum("ij,ij->i", ray, m[owner])
    rr = np.maximum(ray2 - ra * ra, 1e-12)
    aa_o, rho_o, A_par_o = aa[owner], rho[owner], A_par[owner]
    d_min = np.sqrt(np.maximum(aa_o - rA * rA / rr, 0.0))
    disc = rA * rA - rr * (aa_o - rho_o * rho_o)
    hit = disc >= 0
    t = (rA - np.sqrt(np.where(hit, disc, 0.0))) / rr
    hit_t = np.where(hit & (t > 0), t, np.inf)
    side = np.sign(sm) * d_min / np.maximum(rho_o, 1e-6)
    # The point z * ray: its offset from A along the axis, and its squared distance from A.
    wa = z * ra - A_par_o
    w2 = z * z * ray2 - 2.0 * z * (rA + ra * A_par_o) + (aa_o + A_par_o * A_par_o)
    dist = np.sqrt(np.maximum(w2 - wa * wa, 0.0)) - rho_o
    return hit_t, d_min, side, dist


def _colour(rgb: NDArray[np.uint8], depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, axes: BarAxes,
            iu: NDArray[np.int64], il: NDArray[np.int64], tie: NDArray[np.float64], reach: NDArray[np.float64],
            px_mm: NDArray[np.float64], threshold: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(colour_mm2, bar_mm2) per crossing: see TieEvidence and the module docstring.

    Where the wrap can be: it always crosses the top of the upper bar, within about both radii of the
    crossing along it, along one of the crossing's diagonals through (near) its middle. Departures
    gather on that line; the bar's own (rust, ribs, highlights) scatter, so only samples within
    DIAGONAL_DEG of a diagonal, seen from the crossing's middle, are looked at. Nothing else shades
    the upper bar there (the lower bar near a crossing lies in the upper bar's shadow: it would look
    darker there than elsewhere along it, tied or not)."""
    k = len(iu)
    r = 0.5 * axes.diameter_mm
    # Rays from the crossing's middle, DIAGONAL_STEPS of them each side of either diagonal, sampled a
    # pixel apart out to where the wrap leaves the upper bar.
    tie_uv = distort_normalised(tie[:, :2] / tie[:, 2:3], intrinsics)
    d_u, d_l = axes.lines.direction[iu], axes.lines.direction[il]
    diag = np.stack([np.arctan2(d_u[:, 1] + d_l[:, 1], d_u[:, 0] + d_l[:, 0]),
                     np.arctan2(d_u[:, 1] - d_l[:, 1], d_u[:, 0] - d_l[:, 0])], axis=1)
    turns = np.radians(np.linspace(-DIAGONAL_DEG, DIAGONAL_DEG, 2 * DIAGONAL_STEPS + 1))
    angles = (diag[:, :, None] + turns[None, None, :]).reshape(k, -1)  # (K, rays)
    reach_px = np.ceil(((r[iu] + r[il]) * 1.2 + 3.0) / px_mm).astype(np.int64)
    n_t = 2 * reach_px + 1
    per = angles.shape[1] * n_t
    owner = np.repeat(np.arange(k), per)
    local = np.arange(owner.size) - np.repeat(np.cumsum(per) - per, per)
    ray_j = local // n_t[owner]
    t = (local % n_t[owner] - reach_px[owner]).astype(np.float64)
    keep = np.abs(t) >= 1.0
    owner, ray_j, t = owner[keep], ray_j[keep], t[keep]
    ang = angles[owner, ray_j]
    u = np.rint(tie_uv[owner, 0] + t * np.cos(ang)).astype(np.int64)
    v = np.rint(tie_uv[owner, 1] + t * np.sin(ang)).astype(np.int64)
    inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    owner, u, v = owner[inside], u[inside], v[inside]
    gx, gy = block_grid(intrinsics, 1)
    ray = np.stack([gx[v, u], gy[v, u], np.ones(u.size, np.float32)], axis=1).astype(np.float64)
    zs = depth[v, u].astype(np.float64)
    hit_t, _, across, _ = _against_cylinder(ray, np.einsum("ij,ij->i", ray, ray), zs, owner, axes.axis_point[iu],
                                            axes.axis_direction[iu], r[iu])
    # On the upper bar's middle 85 % (colour is disturbed only by the blend of a bar's edge with what
    # lies beside it); where depth says something else stands there (clutter), the colour isn't the
    # bar's; a hole in the depth (a glint on galvanised wire) says nothing.
    usable = np.isfinite(hit_t) & (np.abs(across) <= 0.85) & (
        (zs == 0) | (np.abs(hit_t - zs) <= max(threshold, PIGTAIL_MM)))
    used = np.unique(iu)
    prof = _profiles(rgb, depth, intrinsics, axes, used, iu, il, tie, reach, threshold)
    bins = np.clip(((across + 1.0) * 0.5 * CROSS_BINS).astype(np.int64), 0, CROSS_BINS - 1)
    slot = np.searchsorted(used, iu[owner]) * CROSS_BINS + bins
    ok = usable & prof.known[slot]
    light, chroma = _colour_space(rgb[v, u])
    z_l = (light - prof.light[slot]) / prof.light_sigma[slot]
    z_c = (chroma - prof.chroma[slot]) / prof.chroma_sigma[slot]
    odd = ok & _departs(z_l, z_c)
    area = (px_mm ** 2)[owner]
    bar_mm2 = np.asarray(np.bincount(owner, ok * area, k), dtype=np.float64)
    # Beyond what chance gives there: the bar's rate of departures, and three Poisson sigmas of it.
    expected = np.bincount(owner, ok * prof.rate[slot], k)
    return _beyond_chance(np.bincount(owner, odd, k), expected, area, owner, k), bar_mm2


def _beyond_chance(count: NDArray[np.floating] | NDArray[np.integer],
                   expected: NDArray[np.floating] | NDArray[np.integer], area: NDArray[np.float64],
                   owner: NDArray[np.int64], k: int) -> NDArray[np.float64]:
    """Area (mm^2) of the samples counted beyond what chance gives (``expected``) and three Poisson
    sigmas of it, per crossing (each sample standing for its crossing's mean sample area)."""
    mean_area = np.bincount(owner, area, k) / np.maximum(np.bincount(owner, minlength=k), 1)
    c, e = np.asarray(count, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    return np.asarray(np.maximum(c - e - 3.0 * np.sqrt(e + 1.0), 0.0) * mean_area, dtype=np.float64)


def _colour_space(bgr: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lightness (mean of the channels) and redness ((R - B) / (R + G + B)) of (N, 3) BGR pixels:
    shading scales the first and leaves the second; wire is grey, rust red."""
    px = bgr.astype(np.float64)
    total = px.sum(axis=1) + 3.0
    return total / 3.0, (px[:, 2] - px[:, 0]) / total


def _departs(z_l: NDArray[np.float64], z_c: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether a sample departs from its bar's appearance as wire does: greyer; or darker and no redder
    (black wire; a shadow keeps rust's red); or brighter and somewhat greyer (galvanised wire in the
    sun)."""
    return (z_c < -Z_COLOUR) | ((z_l < -Z_COLOUR) & (z_c < 0.0)) | ((z_l > Z_COLOUR) & (z_c < -1.0))


@dataclass(frozen=True)
class _Profiles:
    """Per (bar, bin across it) slot: median lightness and redness and their robust sigmas; whether the
    slot had samples; the share of its reference samples that depart (``_departs``)."""

    light: NDArray[np.float64]
    light_sigma: NDArray[np.float64]
    chroma: NDArray[np.float64]
    chroma_sigma: NDArray[np.float64]
    known: NDArray[np.bool_]
    rate: NDArray[np.float64]


def _profiles(rgb: NDArray[np.uint8], depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, axes: BarAxes,
              used: NDArray[np.int64], iu: NDArray[np.int64], il: NDArray[np.int64], tie: NDArray[np.float64],
              reach: NDArray[np.float64], threshold: float) -> _Profiles:
    """The appearance across each bar of ``used``, from its image line away from its crossings' reach,
    at places whose depth is that bar's surface (not a crossing bar's, not clutter)."""
    L = axes.lines
    f = float(intrinsics.fx)
    nb = len(used)
    pos = (np.arange(PROFILE_ALONG) + 0.5) / PROFILE_ALONG
    offs = ((np.arange(CROSS_BINS) + 0.5) / CROSS_BINS) * 2.0 - 1.0
    b_of = np.repeat(np.arange(nb), PROFILE_ALONG * CROSS_BINS)
    bars = used[b_of]
    s_along = L.s_min[bars] + np.tile(np.repeat(pos, CROSS_BINS), nb) * (L.s_max - L.s_min)[bars]
    frac = np.tile(offs, nb * PROFILE_ALONG)
    half_w = 0.45 * L.width_px[bars] / f  # inside the silhouette
    xy = L.point[bars] + s_along[:, None] * L.direction[bars] + (frac * half_w)[:, None] * L.normal[bars]
    uv = distort_normalised(xy, intrinsics)
    u = np.rint(uv[:, 0]).astype(np.int64)
    v = np.rint(uv[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    u, v = np.clip(u, 0, intrinsics.width - 1), np.clip(v, 0, intrinsics.height - 1)
    # Away from the bar's crossings (their wire), measured along the bar.
    free = inside & _clear_of_crossings(used, b_of, s_along, L, iu, il, tie, reach)
    ray = np.column_stack([xy, np.ones(len(xy))])
    zs = depth[v, u].astype(np.float64)
    hit_t, _, side, _ = _against_cylinder(ray, np.einsum("ij,ij->i", ray, ray), zs, b_of, axes.axis_point[used],
                                          axes.axis_direction[used], 0.5 * axes.diameter_mm[used])
    free &= (zs > 0) & (np.abs(hit_t - zs) <= threshold + 2.0)
    light, chroma = _colour_space(rgb[v, u])
    slot = b_of * CROSS_BINS + np.clip(((side + 1.0) * 0.5 * CROSS_BINS).astype(np.int64), 0, CROSS_BINS - 1)
    n_slots = nb * CROSS_BINS
    sl, sc, g = light[free], chroma[free], slot[free]
    med_l = grouped_median(g, sl, n_slots)
    med_c = grouped_median(g, sc, n_slots)
    known = np.isfinite(med_l) & (np.bincount(g, minlength=n_slots) >= 8)
    med_l, med_c = np.nan_to_num(med_l), np.nan_to_num(med_c)
    mad_l = np.nan_to_num(grouped_median(g, np.abs(sl - med_l[g]), n_slots))
    mad_c = np.nan_to_num(grouped_median(g, np.abs(sc - med_c[g]), n_slots))
    sig_l = np.maximum(1.4826 * mad_l, np.maximum(3.0, 0.04 * med_l))
    sig_c = np.maximum(1.4826 * mad_c, 0.012)
    departs = _departs((sl - med_l[g]) / sig_l[g], (sc - med_c[g]) / sig_c[g]) & known[g]
    # The rate per slot: highlights gather along one line of a bar (where the sun glints), rust's dark
    # pits anywhere. A few dozen reference samples per slot make a rare departure's rate uncertain:
    # never below the bar's, nor below MIN_RATE.
    counted = np.bincount(g, known[g], n_slots)
    slot_rate = np.bincount(g, departs, n_slots) / np.maximum(counted, 1)
    bar_rate = np.bincount(b_of[free], departs, nb) / np.maximum(np.bincount(b_of[free], known[g], nb), 1)
    rate = np.maximum(slot_rate, np.maximum(np.repeat(bar_rate, CROSS_BINS), MIN_RATE))
    return _Profiles(med_l, sig_l, med_c, sig_c, known, rate)


def _clear_of_crossings(used: NDArray[np.int64], b_of: NDArray[np.int64], s_along: NDArray[np.float64],
                        lines: BarLines, iu: NDArray[np.int64], il: NDArray[np.int64], tie: NDArray[np.float64],
                        reach: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether each profile sample (bar ``used[b_of]``, normalised position ``s_along`` along its line)
    lies beyond the reach (plus 2 mm) of the nearest crossing on that bar."""
    tie_xy = np.tile(tie[:, :2] / tie[:, 2:3], (2, 1))
    own = np.concatenate([iu, il])
    lim = np.tile((reach + 2.0) / np.maximum(tie[:, 2], 1.0), 2)
    on_used = np.isin(own, used)
    own, tie_xy, c_lim = own[on_used], tie_xy[on_used], lim[on_used]
    c_slot = np.searchsorted(used, own)
    k2 = len(own)
    if k2 == 0:
        return np.ones(len(b_of), bool)
    c_s = np.einsum("ij,ij->i", tie_xy - lines.point[own], lines.direction[own])
    span = float(np.max(np.abs(c_s))) + float(np.max(np.abs(s_along))) + 10.0
    key = c_slot * 4.0 * span + c_s
    order = np.argsort(key)
    key, c_lim, c_slot = key[order], c_lim[order], c_slot[order]
    q = b_of * 4.0 * span + s_along
    free = np.ones(len(q), bool)
    pos = np.searchsorted(key, q)
    for near in (pos - 1, pos):
        ok = (near >= 0) & (near < k2)
        j = np.clip(near, 0, k2 - 1)
        free &= ~(ok & (c_slot[j] == b_of) & (np.abs(key[j] - q) <= c_lim[j]))
    return free


def _clear_radius(axes: BarAxes, iu: NDArray[np.int64], il: NDArray[np.int64], tie: NDArray[np.float64],
                  plane: TopLayer) -> NDArray[np.float64]:
    """Per crossing, the plan distance (mm) from its tie point to the nearest bar line other than its
    own two, less that bar's radius (inf when there is none). Lines, not seen extents: a bar ending
    short of the crossing only makes the neighbourhood smaller."""
    n = plane.normal
    P = axes.axis_point - np.outer(axes.axis_point @ n, n)
    D = axes.axis_direction - np.outer(axes.axis_direction @ n, n)
    D /= np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
    T = tie - np.outer(tie @ n, n)
    w = T[:, None, :] - P[None, :, :]
    along = np.einsum("kbi,bi->kb", w, D)
    dist = np.linalg.norm(w - along[:, :, None] * D[None, :, :], axis=2) - 0.5 * axes.diameter_mm[None, :]
    rows = np.arange(len(iu))
    dist[rows, iu] = np.inf
    dist[rows, il] = np.inf
    return np.asarray(dist.min(axis=1) if dist.shape[1] else np.full(len(iu), np.inf), dtype=np.float64)


EVIDENCE_MM2 = 10.0
"""Evidence (colour + DEPTH_WEIGHT x depth, mm^2 of samples, beyond chance) at which a crossing is
called tied: confidence 0.5. Chosen on the simulator's suites for few false "tied" (docs/vision.md)."""
DEPTH_WEIGHT = 0.25
"""Depth evidence counts a quarter: at these cameras' noise a pigtail is a few samples, and clutter or
a neighbouring tie's wire near the crossing gives as many."""
TALL_MM2 = 20.0
"""This much material higher than a pigtail stands means clutter beside the crossing: not judged."""
MIN_SEEN = 0.5
"""A crossing whose neighbourhood returned depth on less than this share is not judged."""
UNJUDGED_CONFIDENCE = 0.25
"""The most confidence a crossing that was not judged gets (below 0.5: reported untied)."""


def tie_decision(evidence: TieEvidence) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """(tied, tied_confidence) per crossing. The confidence is 1 - 2^(-E / EVIDENCE_MM2) of the
    evidence E = colour + DEPTH_WEIGHT x depth (0.5 at the threshold, 0 without any), capped at
    UNJUDGED_CONFIDENCE where clutter stands beside the crossing or too little of it was seen: a
    missed tie reported done is the error to avoid."""
    e = evidence.colour_mm2 + DEPTH_WEIGHT * evidence.depth_mm2
    confidence = 1.0 - np.exp2(-e / EVIDENCE_MM2)
    unjudged = (evidence.tall_mm2 >= TALL_MM2) | (evidence.seen < MIN_SEEN)
    confidence = np.where(unjudged, np.minimum(confidence, UNJUDGED_CONFIDENCE), confidence)
    return confidence >= 0.5, np.asarray(confidence, dtype=np.float64)
