"""Camera stations cover the mat, run in a serpentine, respect reach, and hand over in order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from calibration.transforms import make_transform, rot_x, rot_z
from motion.stations import (
    FieldOfView,
    Station,
    StationUnreachableError,
    assign_to_stations,
    next_station,
    plan_stations,
    region_samples,
)

FOV = FieldOfView.from_intrinsics(1280, 720, 914.0, 915.8, 643.5, 358.0)  # ~70 x 43 degrees
T_FLANGE_CAMERA = make_transform(rot_z(np.radians(0.8)) @ rot_x(np.radians(1.2)), [2.0, -95.0, 62.0])
MAT_TOP = -300.0


def mat_corners(length: float = 1200.0, width: float = 800.0, angle_deg: float = 91.5,
                origin: tuple[float, float] = (1060.0, -600.0)) -> np.ndarray:
    local = np.array([[0.0, 0.0], [length, 0.0], [length, width], [0.0, width]])
    return local @ rot_z(np.radians(angle_deg))[:2, :2].T + np.asarray(origin)


def plan(region: np.ndarray, **kw: object) -> tuple[Station, ...]:
    args: dict[str, object] = dict(border_margin_mm=20.0, crossing_margin_mm=100.0)
    args.update(kw)
    return plan_stations(region, FOV, 700.0, MAT_TOP, T_FLANGE_CAMERA, **args)  # type: ignore[arg-type]


def covered(stations: tuple[Station, ...], points: np.ndarray) -> np.ndarray:
    hits = np.zeros(len(points), dtype=bool)
    for s in stations:
        hits |= s.well_inside(points)
    return hits


@pytest.mark.parametrize("angle_deg", [0.0, 91.5, 30.0])
@pytest.mark.parametrize("size", [(1200.0, 800.0), (2600.0, 1100.0), (300.0, 200.0)])
def test_every_point_of_the_mat_is_well_inside_some_station(angle_deg: float, size: tuple[float, float]) -> None:
    region = mat_corners(*size, angle_deg=angle_deg)
    stations = plan(region)
    samples = region_samples(region, 5.0)
    assert covered(stations, samples).all()
    # Corners are the hardest points; check them exactly.
    assert covered(stations, region).all()


def test_non_rectangular_region_is_covered_without_useless_stations() -> None:
    l_shape = np.array([[0, 0], [2000, 0], [2000, 600], [700, 600], [700, 1600], [0, 1600]], dtype=float)
    stations = plan(l_shape)
    samples = region_samples(l_shape, 5.0)
    assert covered(stations, samples).all()
    for s in stations:  # each station sees some of the region well
        assert s.well_inside(samples).any()
    full_box = plan(np.array([[0, 0], [2000, 0], [2000, 1600], [0, 1600]], dtype=float))
    assert len(stations) < len(full_box)


def test_neighbouring_views_overlap_by_twice_the_crossing_margin() -> None:
    stations = plan(mat_corners(2600.0, 1100.0))
    a, b = stations[0].half_extent_mm
    steps = [np.linalg.norm(s.centre_mm - t.centre_mm) for s, t in itertools.pairwise(stations)]
    # Consecutive stations are neighbours; their usable views overlap by >= 2 x 100 mm.
    assert all(step <= 2 * max(a, b) - 2 * 100.0 + 1e-6 for step in steps)


def test_serpentine_order_starting_near_the_start() -> None:
    region = mat_corners(2600.0, 1100.0, angle_deg=0.0, origin=(0.0, 0.0))
    stations = plan(region, start_xy_mm=(2700.0, -50.0))
    assert [s.index for s in stations] == list(range(len(stations)))
    centres = np.array([s.centre_mm for s in stations])
    # Starts at the corner nearest the start point (high x, low y) ...
    assert centres[0, 0] == centres[:, 0].max() and centres[0, 1] == centres[:, 1].min()
    # ... and never jumps: every step goes to an adjacent grid cell (one pitch along one axis).
    pitches = {round(abs(d), 3) for d in np.diff(centres, axis=0).ravel() if abs(d) > 1e-6}
    assert len(pitches) <= 2
    for d in np.diff(centres, axis=0):
        assert np.count_nonzero(np.abs(d) > 1e-6) == 1
    # Rows run along the longer side (x) and alternate direction.
    ys = np.unique(centres[:, 1].round(3))
    rows = [centres[np.isclose(centres[:, 1], y)] for y in ys]
    directions = [np.sign(r[-1, 0] - r[0, 0]) for r in rows if len(r) > 1]
    assert all(d1 == -d2 for d1, d2 in itertools.pairwise(directions))


def test_station_poses_look_straight_down_and_match_the_flange() -> None:
    for s in plan(mat_corners()):
        assert np.allclose(s.T_base_flange @ T_FLANGE_CAMERA, s.T_base_camera)
        assert np.allclose(s.T_base_camera[:3, 2], [0.0, 0.0, -1.0])  # optical axis down
        assert s.T_base_camera[2, 3] == pytest.approx(MAT_TOP + 700.0)
        assert np.allclose(s.T_base_camera[:2, 3], s.centre_mm)
        a, b = s.half_extent_mm
        ha, hb = FOV.half_extent_mm(700.0)
        assert (a, b) == pytest.approx((ha - 20.0, hb - 20.0))
        # The footprint polygon is the usable view: its corners are in it, just not well inside.
        assert s.in_footprint(s.footprint_base_mm * (1 - 1e-9) + s.centre_mm * 1e-9).all()
        assert not s.well_inside(s.footprint_base_mm).any()


def test_unreachable_station_raises_naming_it() -> None:
    region = mat_corners(2600.0, 1100.0, angle_deg=0.0, origin=(0.0, 0.0))
    def reachable(T: np.ndarray) -> bool:
        return bool(T[0, 3] < 2000.0)
    with pytest.raises(StationUnreachableError, match=r"station \d+ \(view centre .*\) is out of the arm's reach"):
        plan(region, reachable=reachable)
    reported = plan(region, reachable=reachable, on_unreachable="report")
    assert any(not s.reachable for s in reported) and any(s.reachable for s in reported)
    for s in reported:
        assert s.reachable == (s.T_base_flange[0, 3] < 2000.0)


def test_assignment_and_hand_over_follow_the_order() -> None:
    region = mat_corners(2600.0, 1100.0, angle_deg=0.0, origin=(0.0, 0.0))
    stations = plan(region)
    rng = np.random.default_rng(0)
    crossings = rng.uniform([0.0, 0.0], [2600.0, 1100.0], (300, 2))
    owner = assign_to_stations(stations, crossings)
    assert (owner >= 0).all()
    for i, k in enumerate(owner):
        assert stations[k].well_inside(crossings[i : i + 1])[0]
        assert not any(s.well_inside(crossings[i : i + 1])[0] for s in stations[:k])  # first that sees it
    assert next_station(stations, []) is stations[0]
    assert next_station(stations, [0, 1]) is stations[2]
    assert next_station(stations, range(len(stations))) is None


def test_hand_over_skips_unreachable_stations() -> None:
    region = mat_corners(2600.0, 1100.0, angle_deg=0.0, origin=(0.0, 0.0))
    stations = plan(region, reachable=lambda T: bool(T[0, 3] > 500.0), on_unreachable="report")
    first = next_station(stations, [])
    assert first is not None and first.reachable
    assert all(not s.reachable for s in stations[: first.index])
    owner = assign_to_stations(stations, np.array([[20.0, 20.0]]))
    assert owner[0] == -1 or stations[owner[0]].reachable


@pytest.mark.parametrize(
    ("region", "kw", "match"),
    [
        (np.zeros((4, 3)), {}, r"\(M >= 3, 2\) polygon"),
        (np.array([[0, 0], [1, 1], [2, 2]], dtype=float), {}, "degenerate|no area"),
        (mat_corners(), {"crossing_margin_mm": 300.0}, "leave nothing well inside"),
        (mat_corners(), {"border_margin_mm": -1.0}, "must not be negative"),
    ],
)
def test_bad_inputs_are_rejected(region: np.ndarray, kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        plan(region, **kw)


def test_field_of_view_validation() -> None:
    with pytest.raises(ValueError, match="horizontal_rad"):
        FieldOfView(0.0, 0.5)
    fov = FieldOfView(np.radians(90.0), np.radians(60.0))
    assert fov.half_extent_mm(500.0) == pytest.approx((500.0, 500.0 * np.tan(np.radians(30.0))))
