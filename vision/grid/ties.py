"""Tied or untied: is the wire of an earlier tie on a crossing?

A tie is annealed wire, 1.2-1.6 mm thick, wrapped diagonally round the two bars and twisted into a
pigtail 10-25 mm long that sticks out from a corner of the crossing; the wire is black annealed steel or
galvanised. From above, the wrap always crosses the top of the upper bar along one of the crossing's
diagonals, through (near) its middle. Depth can't see it: the wrap stands a millimetre or so proud of
the bar, under a ToF camera's noise (2-4 mm at a metre), and a pigtail is a few pixels. Colour can:
black and galvanised wire are both greyer than rust, black wire darker than any finish of bar.

So the evidence is the upper bar's samples along the diagonals (within a few degrees, seen from the
crossing's middle, out to where the wrap leaves the bar) whose colour departs from that bar's own
appearance elsewhere along it, at the same place across it (shading, highlights and rust vary across a
bar far more than along it): greyer, or darker and no redder, or brighter and greyer. Rust and ribs
depart by chance too; what the bar shows elsewhere, at the same place across it, and three Poisson
sigmas of it, are subtracted. The upper bar is used because nothing shades it at a crossing (the lower
bar lies in the upper one's shadow there, tied or not).

What must not happen is a missed tie reported done, so a crossing that can't be judged is reported
untied with a low confidence: clutter within a tie's reach (its colours and shadows are no bar's), too
little of the bar seen, no colour image. A wire narrower than a pixel shows little: the bench reports
the accuracy by camera height.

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
"""The longest pigtail: what a tie reaches past its crossing's corner."""
CLEAR_MM = 3.0
"""A sample shows the upper bar when its depth lies within this (and 3 sigma of the noise, and a
pigtail's length) of the fitted cylinder's surface."""
CROSS_BINS = 8
"""Bins across a bar for its appearance profile."""
PROFILE_ALONG = 48
"""Reference positions sampled along each bar (away from its crossings)."""
Z_COLOUR = 3.5
"""A sample departs from its bar's appearance beyond this many robust sigmas."""
DIAGONAL_DEG = 12.0
"""Samples within this angle of a diagonal, seen from the crossing's middle, may show the wrap (a tie
is wrapped along a diagonal, turned by a few degrees; the two bars' directions are fitted to a
fraction of a degree)."""
DIAGONAL_STEPS = 2
"""Rays each side of a diagonal sampled within DIAGONAL_DEG."""
MIN_RATE = 0.005
"""The least rate of departing samples assumed for any bar (rust and ribs have heavy tails)."""


@dataclass(frozen=True)
class TieEvidence:
    """Per crossing (arrays of length K).

    ``colour_mm2``: upper-bar samples along the diagonals departing from the bar's appearance, beyond
    chance (mm^2 of samples; see ``_colour``).
    ``looked_mm2``: the samples looked at (mm^2; 0 without colour).
    ``usable``: share of the samples along the diagonals on the fitted upper bar that showed it (not
    something standing on it, and a reference known), in [0, 1].
    ``near_clutter``: clutter's footprint lies within a tie's reach of the crossing.
    ``resolution_mm``: the image's pixel at the crossing, mm.
    """

    colour_mm2: NDArray[np.float64]
    looked_mm2: NDArray[np.float64]
    usable: NDArray[np.float64]
    near_clutter: NDArray[np.bool_]
    resolution_mm: NDArray[np.float64]


def tie_evidence(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, plane: TopLayer, axes: BarAxes,
                 iu: NDArray[np.int64], il: NDArray[np.int64], tie: NDArray[np.float64], noise_mm: float,
                 rgb: NDArray[np.uint8] | None = None,
                 clutter_mm: NDArray[np.float64] | None = None) -> TieEvidence:
    """The evidence of a tie at each crossing (upper bar ``iu``, lower bar ``il`` of ``axes``, tie
    points ``tie`` (K, 3)), from the registered ``rgb`` (BGR uint8; without it, none) and the
    full-resolution ``depth`` (uint16 mm, 0 = no return), which says where the upper bar's surface is.
    ``clutter_mm``: each crossing's plan distance to clutter's footprint (mm; inf for none).
    ``noise_mm``: the depth noise, which sets how far a sample may stand off a bar's surface and still
    show the bar."""
    k = len(iu)
    r = 0.5 * axes.diameter_mm
    px_mm = np.maximum(tie[:, 2], 1.0) / float(intrinsics.fx)
    # Clutter within a pigtail's reach of the crossing's corner makes it unjudged; the wrap lies on the
    # upper bar within about both radii of the crossing, so the bar's appearance is read beyond that.
    near = np.zeros(k, bool)
    if clutter_mm is not None:
        near = np.asarray(clutter_mm) < 1.5 * np.maximum(r[iu], r[il]) + PIGTAIL_MM
    wrap = 1.5 * (r[iu] + r[il]) + 5.0
    if k == 0 or rgb is None:
        z = np.zeros(k)
        return TieEvidence(z, z, z, near, px_mm)
    colour_mm2, looked_mm2, usable = _colour(rgb, depth, intrinsics, axes, iu, il, tie, wrap, px_mm,
                                             max(CLEAR_MM, 3.0 * noise_mm))
    return TieEvidence(colour_mm2, looked_mm2, usable, near, px_mm)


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
            px_mm: NDArray[np.float64], threshold: float
            ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(colour_mm2, looked_mm2, usable) per crossing: see TieEvidence and the module docstring.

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
    gx, gy = block_grid(intrinsics, 1)  # pixel centres at step 1; built by vision.api.prepare_camera
    ray = np.stack([gx[v, u], gy[v, u], np.ones(u.size, np.float32)], axis=1).astype(np.float64)
    zs = depth[v, u].astype(np.float64)
    hit_t, _, across, _ = _against_cylinder(ray, np.einsum("ij,ij->i", ray, ray), zs, owner, axes.axis_point[iu],
                                            axes.axis_direction[iu], r[iu])
    # On the upper bar's middle 85 % (colour is disturbed only by the blend of a bar's edge with what
    # lies beside it); where depth says something else stands there (clutter), the colour isn't the
    # bar's; a hole in the depth (a glint on galvanised wire) says nothing.
    on_bar = np.isfinite(hit_t) & (np.abs(across) <= 0.85)
    usable = on_bar & ((zs == 0) | (np.abs(hit_t - zs) <= max(threshold, PIGTAIL_MM)))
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
    looked_mm2 = np.asarray(np.bincount(owner, ok * area, k), dtype=np.float64)
    # Beyond what chance gives there: the slot's rate of departures, and three Poisson sigmas of it.
    expected = np.bincount(owner, ok * prof.rate[slot], k)
    usable = np.bincount(owner, ok, k) / np.maximum(np.bincount(owner, on_bar, k), 1)
    return _beyond_chance(np.bincount(owner, odd, k), expected, area, owner, k), looked_mm2, usable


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


EVIDENCE_MM2 = 5.0
"""Evidence (mm^2 of departing samples beyond chance, samples counted once per ray they lie on) at which
a crossing is called tied: confidence 0.5. Chosen on the simulator's suites for few false "tied"
(docs/vision.md)."""
MIN_USABLE = 0.3
"""A crossing where less than this share of the samples along its diagonals showed the upper bar
(holes, something standing on it, the frame's edge) is not judged."""
UNJUDGED_CONFIDENCE = 0.25
"""The most confidence a crossing that was not judged gets (below 0.5: reported untied)."""


def tie_decision(evidence: TieEvidence) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """(tied, tied_confidence) per crossing. The confidence is 1 - 2^(-E / EVIDENCE_MM2) of the
    evidence E (0.5 at the threshold, 0 without any), capped at UNJUDGED_CONFIDENCE where clutter lies
    within a tie's reach (its colours and shadows are no bar's) or too little of the crossing was seen:
    a missed tie reported done is the error to avoid."""
    confidence = 1.0 - np.exp2(-evidence.colour_mm2 / EVIDENCE_MM2)
    unjudged = evidence.near_clutter | (evidence.usable < MIN_USABLE)
    confidence = np.where(unjudged, np.minimum(confidence, UNJUDGED_CONFIDENCE), confidence)
    return confidence >= 0.5, np.asarray(confidence, dtype=np.float64)
