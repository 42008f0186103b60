"""The simulated cell assembled: world, clock, arm, camera and gun, sharing one simulated clock.

The camera renders from, and the gun ties at, the arm's TRUE flange pose through the rig's TRUE tool
offsets; the sim arm reports its nominal model of it, as a real one does. With an external arm port (the
real UR driver talking to the fake controller) the camera and gun ride on what that port reports, so the
same world scores both, without the sim arm's kinematic error. The world's systematic errors
(``SimOptions.errors``) shape the rig, the camera's depth and the arm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import apply, make_transform, rot_z
from mocks.gun_nose import GunNose
from mocks.mat import MatSpec
from mocks.mat_surface import MatSurface
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_camera import MatScene, SimCamera
from mocks.sim_clock import SimClock
from mocks.sim_errors import SimErrors
from mocks.sim_gun import SimGun
from mocks.sim_world import SimWorld
from mocks.tof_artefacts import ToFArtefacts
from motion.poses import tool_down_pose

WORLD_STATE_FILE = "sim_world.json"


@dataclass(frozen=True)
class SimOptions:
    mat_seed: int = 7
    clutter_count: int = 2
    missing_bar_fraction: float = 0.0
    artefacts: str = "standard"
    render_seed: int = 1
    nose: GunNose = field(default_factory=GunNose)
    mat_size_mm: tuple[float, float] = (1200.0, 800.0)
    errors: SimErrors = field(default_factory=SimErrors.ideal)


def make_rig(options: SimOptions) -> SimRig:
    """The world's TRUE rig: its mat, and the tools, camera and arm as its systematic errors make them."""
    base = SimRig(errors=options.errors)
    spec: MatSpec = replace(base.mat_spec, seed=options.mat_seed, clutter_count=options.clutter_count,
                            missing_bar_fraction=options.missing_bar_fraction, length_x_mm=options.mat_size_mm[0],
                            width_y_mm=options.mat_size_mm[1])
    return replace(base, mat_spec=spec, T_base_mat=mat_in_front_of_the_base(*options.mat_size_mm))


def mat_in_front_of_the_base(length_x_mm: float, width_y_mm: float) -> NDArray[np.float64]:
    """Where a mat of this size lies (``T_base_mat``): its length across the arm's front, centred on it, its
    near edge 260 mm in front of the base and its far edge ``width_y_mm`` beyond, 600 mm below the base
    and turned 1.5° off square (nobody lays a mat square to the arm). A mat wider or longer than the arm
    reaches needs the base moved (``[base]``)."""
    return make_transform(rot_z(np.radians(91.5)), [260.0 + width_y_mm, -length_x_mm / 2.0, -600.0])


def artefacts_named(name: str) -> ToFArtefacts:
    presets = {"none": ToFArtefacts.none, "standard": ToFArtefacts.standard, "hard": ToFArtefacts.hard}
    if name not in presets:
        raise ValueError(f"unknown artefact preset {name!r}; choose one of {', '.join(presets)}")
    return presets[name]()


HOME_RADIUS_MM = 800.0
"""The start pose is at most this far out from the base (a mat larger than the arm reaches)."""


def home_flange_pose(rig: SimRig) -> NDArray[np.float64]:
    """A safe start pose: high above the middle of the mat (or of its part nearest the arm, for a mat larger
    than the arm reaches), tool pointing down."""
    centre = rig.build_mat().tie_points_base().mean(axis=0)
    out = float(np.hypot(centre[0], centre[1]))
    if out > HOME_RADIUS_MM:
        centre[:2] *= HOME_RADIUS_MM / out
    return tool_down_pose([centre[0], centre[1], centre[2] + 700.0], 0.0)


@dataclass
class SimCell:
    """The parts of one simulated cell. ``arm`` is None when an external arm port is used."""

    rig: SimRig
    world: SimWorld
    clock: SimClock
    camera: SimCamera
    gun: SimGun
    arm: SimArm | None

    def mat_outline_base_mm(self) -> NDArray[np.float64]:
        """The top mat's outline in base XY (4, 2), as an integrator would measure and configure it."""
        s = self.rig.mat_spec
        corners = np.array([[0, 0, 0], [s.length_x_mm, 0, 0], [s.length_x_mm, s.width_y_mm, 0],
                            [0, s.width_y_mm, 0]], dtype=float)
        return apply(self.rig.T_base_mat, corners)[:, :2]

    def mat_top_z_mm(self) -> float:
        """Height of the top of the top mat (the tie points) in the base frame."""
        return float(apply(self.rig.T_base_mat, np.array([0.0, 0.0, self.world.mat.tie_height_mm]))[2])

    def move_base(self, T_site_base: NDArray[np.float64]) -> None:
        """The arm's base now truly stands at ``T_site_base`` (4x4, mm): the camera, the gun and the arm's
        touch all meet the mat where it now lies relative to the base."""
        self.world.place_base(T_site_base)
        self.camera.set_scene(MatScene(self.world.mat, self.camera.scene_artefacts(), self.world.tied_crossings))
        if self.arm is not None:
            self.arm.surface = MatSurface(self.world.mat)



def build_sim_cell(options: SimOptions, state_dir: Path,
                   external_flange_pose: Callable[[], NDArray[np.float64]] | None = None,
                   external_steady: Callable[[], bool] | None = None) -> SimCell:
    """Assemble the sim. Its world state persists in ``state_dir`` (loaded if present)."""
    rig = make_rig(options)
    world = SimWorld(rig, Path(state_dir) / WORLD_STATE_FILE, options.nose)
    clock = SimClock(world.sim_time_s)
    arm: SimArm | None = None
    if external_flange_pose is None:
        arm = SimArm(rig, clock, home_flange_pose(rig), surface=MatSurface(world.mat), seed=options.render_seed,
                     strict_paths=True)
        flange_pose: Callable[[], NDArray[np.float64]] = arm.true_flange_pose
        steady: Callable[[], bool] = lambda: arm.status().steady  # noqa: E731
    else:
        flange_pose = external_flange_pose
        steady = external_steady or (lambda: True)
    scene = MatScene(world.mat, artefacts_named(options.artefacts), world.tied_crossings)
    camera = SimCamera(scene, flange_pose, rig.T_flange_camera, rig.intrinsics, rig.camera_serial, clock.now,
                       seed=options.render_seed, errors=rig.errors, advance=clock.advance)
    gun = SimGun(world, flange_pose, steady, clock)
    return SimCell(rig, world, clock, camera, gun, arm)
