"""Touch-off on the UR: the contact-surface format, the fake's touch model, and URArm.move_until_contact
driving the real ur_rtde client against the fake controller subprocess."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.ports import ContactSensingArm, Tool
from drivers.ur_arm import ContactUnsupportedError, URArm
from mocks.trajectory import plan_trajectory
from mocks.ur_controller import FakeControllerProcess, controller_args, launch
from mocks.ur_controller.contact import STOP_DECEL_MM_S2, find_touch, touch_legs
from mocks.ur_controller.contact_surface import (
    Box,
    ContactSurface,
    ContactSurfaceError,
    Cylinder,
    HorizontalPlane,
    TouchModel,
)
from motion.poses import tool_down_pose
from motion.waypoint import Waypoint

BAR_TOP_MM = 120.0  # a bar of radius 8 along y at x = 600, its top at z = 120
BAR = Cylinder((600.0, -300.0, 112.0), (600.0, 300.0, 112.0), 8.0)
SURFACE = ContactSurface((HorizontalPlane(0.0), BAR, Box((800.0, 0.0, 50.0), (100.0, 40.0, 100.0), math.pi / 4)))


# ----- the format ------------------------------------------------------------------------------------------
def test_the_surface_file_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "surface.json"
    surface = ContactSurface(SURFACE.solids, TouchModel(overshoot_mm=0.4, rest_mm=0.1, noise_mm=0.0))
    surface.write(path)
    data = json.loads(path.read_text())
    assert data["format"] == "rebar-cell/contact-surface" and data["units"] == "mm" and data["frame"] == "base"
    assert [s["type"] for s in data["surfaces"]] == ["plane", "cylinder", "box"]
    assert ContactSurface.read(path) == surface


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(colour="red"), "unknown keys"),
    (lambda d: d["surfaces"][1].update(radius_mm=-1.0), "radius_mm must be positive"),
    (lambda d: d["surfaces"][1].update(start_mm=[0.0, 0.0]), "list of three numbers"),
    (lambda d: d["surfaces"][0].update(z_mm=float("nan")), "finite number"),
    (lambda d: d["surfaces"][0].update(z_mm=True), "finite number"),
    (lambda d: d["surfaces"].append({"type": "cone"}), "type must be"),
    (lambda d: d.update(units="m"), "units 'mm'"),
    (lambda d: d["touch"].update(overshoot_mm=-0.1), "at least 0"),
])
def test_a_bad_surface_file_is_refused_naming_the_entry(edit: Callable[[dict[str, Any]], None], message: str) -> None:
    data = SURFACE.to_json()
    edit(data)
    with pytest.raises(ContactSurfaceError, match=message):
        ContactSurface.from_json(data)


def test_a_downward_segment_enters_each_solid_at_its_surface() -> None:
    # Onto the bar's top, onto the floor beside it, into the turned box through its top face.
    f = SURFACE.first_entry([600.0, 0.0, 200.0], [600.0, 0.0, 100.0])
    assert f is not None and 200.0 - 100.0 * f == pytest.approx(BAR_TOP_MM)
    f = SURFACE.first_entry([650.0, 0.0, 50.0], [650.0, 0.0, -50.0])
    assert f is not None and 50.0 - 100.0 * f == pytest.approx(0.0)
    f = SURFACE.first_entry([800.0, 25.0, 200.0], [800.0, 25.0, 0.0])  # inside the box only once it is turned
    assert f is not None and 200.0 - 200.0 * f == pytest.approx(100.0)
    assert Box((800.0, 0.0, 50.0), (100.0, 40.0, 100.0)).interval(np.array([800.0, 25.0, 200.0]),
                                                                   np.array([0.0, 0.0, -200.0]))[0] > 1.0
    # Sideways into the bar: it enters at the bar's radius.
    f = SURFACE.first_entry([560.0, 0.0, 112.0], [600.0, 0.0, 112.0])
    assert f is not None and 560.0 + 40.0 * f == pytest.approx(592.0)
    # Nothing below the segment's end, and a segment that starts inside a solid is not a new contact.
    assert SURFACE.first_entry([600.0, 0.0, 200.0], [600.0, 0.0, 130.0]) is None
    assert SURFACE.first_entry([600.0, 0.0, 115.0], [600.0, 0.0, 100.0]) is None


# ----- the touch model -------------------------------------------------------------------------------------------
def test_a_touch_is_detected_past_the_surface_and_the_arm_comes_back_to_where_it_began() -> None:
    surface = ContactSurface((BAR,), TouchModel(overshoot_mm=0.3, rest_mm=0.05, noise_mm=0.0))
    start = tool_down_pose([600.0, 0.0, 160.0])
    trajectory = plan_trajectory(start, [Waypoint(tool_down_pose([600.0, 0.0, 80.0]), 20.0, 500.0)])
    rng = np.random.default_rng(0)
    touch = find_touch(trajectory, surface, rng)
    assert touch is not None
    assert touch.p_entry[2] == pytest.approx(BAR_TOP_MM, abs=1e-3)
    assert trajectory.position_at(touch.t_detect)[2] == pytest.approx(BAR_TOP_MM - 0.3, abs=1e-4)
    assert touch.step_back == round(0.3 / 20.0 / 0.002)  # cycles from the contact's start to its detection
    legs = touch_legs(trajectory, touch, surface, rng)
    braked = legs[1].pose(legs[1].duration)[:3, 3]
    assert braked[2] == pytest.approx(BAR_TOP_MM - 0.3 - 20.0**2 / (2 * STOP_DECEL_MM_S2), abs=1e-4)
    rest = legs[2].pose(legs[2].duration)[:3, 3]
    np.testing.assert_allclose(rest, [600.0, 0.0, BAR_TOP_MM - 0.05], atol=1e-6)
    # A move that ends before the threshold trips is not a detected contact.
    short = plan_trajectory(start, [Waypoint(tool_down_pose([600.0, 0.0, 119.9]), 20.0, 500.0)])
    assert find_touch(short, surface, rng) is None


# ----- the driver against the fake -----------------------------------------------------------------------------
TIME_SCALE = 20.0
POSE_TOL_MM = 0.1


@pytest.fixture(scope="module")
def fake(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FakeControllerProcess]:
    path = tmp_path_factory.mktemp("contact") / "surface.json"
    ContactSurface((HorizontalPlane(0.0), BAR), TouchModel(overshoot_mm=0.3, rest_mm=0.05, noise_mm=0.02)).write(path)
    with launch(time_scale=TIME_SCALE, extra_args=controller_args(contact_surface=path)) as f:
        yield f


@pytest.fixture(scope="module")
def arm(fake: FakeControllerProcess) -> Iterator[URArm]:
    with URArm(fake.host, connect_timeout_s=2.0, stale_after_s=0.5, reconnect_backoff_s=0.1,
               tcp_offsets={Tool.FLANGE: np.eye(4)}) as a:
        yield a


def test_urarm_is_a_contact_sensing_arm(arm: URArm) -> None:
    assert isinstance(arm, ContactSensingArm)
    assert arm.supports_contact


def test_a_touch_off_ends_on_the_bar_and_reports_the_contact(arm: URArm, fake: FakeControllerProcess) -> None:
    arm.move_linear(tool_down_pose([600.0, 0.0, 160.0]), 250.0, 1200.0)
    end = tool_down_pose([600.0, 0.0, 90.0])  # 30 mm below the bar's top: only a contact stops it short
    contact = arm.move_until_contact(end, 20.0, 500.0)
    assert contact.touched
    z = contact.T_base_tcp[2, 3]
    assert BAR_TOP_MM - 0.2 < z < BAR_TOP_MM + 0.05  # on the bar: rest 0.05 mm in, noise and repeatability
    np.testing.assert_allclose(contact.T_base_tcp[:2, 3], [600.0, 0.0], atol=POSE_TOL_MM)
    np.testing.assert_allclose(arm.tcp_pose(), contact.T_base_tcp, atol=0.02)
    state = fake.state()
    assert state["contact"]["detected"] and not state["contact"]["armed"] and not state["moving"]
    # Detection is off again: an ordinary move goes where it is sent, through where the bar would stop it.
    arm.move_linear(tool_down_pose([600.0, 0.0, 160.0]), 250.0, 1200.0)
    arm.move_linear(tool_down_pose([650.0, 0.0, 60.0]), 250.0, 1200.0)
    assert arm.tcp_pose()[2, 3] == pytest.approx(60.0, abs=POSE_TOL_MM)


def test_a_touch_off_that_meets_nothing_ends_at_its_end_pose(arm: URArm, fake: FakeControllerProcess) -> None:
    arm.move_linear(tool_down_pose([700.0, 0.0, 160.0]), 250.0, 1200.0)
    end = tool_down_pose([700.0, 0.0, 20.0])  # above the floor
    contact = arm.move_until_contact(end, 50.0, 500.0)
    assert not contact.touched
    np.testing.assert_allclose(contact.T_base_tcp[:3, 3], end[:3, 3], atol=POSE_TOL_MM)
    assert not fake.state()["contact"]["armed"]


def test_a_cb3_refuses_touch_off_before_anything_moves() -> None:
    with launch(time_scale=TIME_SCALE, extra_args=["--polyscope-version", "3.15.7.106331"]) as cb3, \
            URArm(cb3.host, connect_timeout_s=2.0, stale_after_s=0.5) as arm:
        assert not arm.supports_contact
        before = cb3.state()["commands"]
        with pytest.raises(ContactUnsupportedError, match="3.15.7 has no contact detection"):
            arm.move_until_contact(tool_down_pose([600.0, -100.0, 300.0]), 20.0, 500.0)
        assert cb3.state()["commands"] == before  # no command reached the controller
        assert not cb3.state()["moving"]


def test_the_documented_example_loads() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "ur-fake-controller.md").read_text(encoding="utf-8")
    section = doc[doc.index("### Contact surface"):]
    example = section[section.index("```json") + len("```json"):section.index("```", section.index("```json") + 7)]
    surface = ContactSurface.from_json(json.loads(example))
    assert [type(s) for s in surface.solids] == [HorizontalPlane, Cylinder, Box]
    assert surface.touch == TouchModel()  # the documented defaults are the code's
