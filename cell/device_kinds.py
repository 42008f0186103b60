"""The real devices' kinds: each builds its driver from its settings, importing the SDK only then.

A machine without depthai or ur_rtde can still validate a configuration and run the simulator; the
SDK is imported when a device of that kind is actually built.
"""

from __future__ import annotations

from typing import Any

from cell.registry import BuildContext, DeviceRegistry
from drivers.settings import (
    McuGunSettings,
    OakCameraSettings,
    RelayGunSettings,
    ReplayCameraSettings,
    URArmSettings,
)
from motion.reach import ReachSphere


def arm_reach(settings: Any) -> ReachSphere:
    """The reach sphere the cell believes in, from an arm's settings (shoulder and reach, mm)."""
    return ReachSphere(settings.shoulder_mm, settings.reach_mm)


def _oak(settings: OakCameraSettings, context: BuildContext) -> Any:
    from drivers.oak_camera import OakCamera

    return OakCamera(device_id=settings.device_id, fps=settings.fps, size=(settings.width, settings.height),
                     frame_timeout_s=settings.timeout_s, tof_profile=settings.tof_profile)


def _replay(settings: ReplayCameraSettings, context: BuildContext) -> Any:
    from drivers.replay_camera import ReplayCamera

    return ReplayCamera(settings.source, loop=settings.loop)


def _ur(settings: URArmSettings, context: BuildContext) -> Any:
    from drivers.ur_arm import URArm

    return URArm(settings.host, connect_timeout_s=settings.connect_timeout_s, reach=arm_reach(settings),
                 path_start_timeout_s=settings.path_start_timeout_s, upper_range_registers=settings.upper_registers)


def _mcu(settings: McuGunSettings, context: BuildContext) -> Any:
    from drivers.gun_mcu import McuGun

    return McuGun(settings.port, ack_timeout_s=settings.ack_timeout_s, done_timeout_s=settings.done_timeout_s,
                  boot_timeout_s=settings.boot_timeout_s, allow_protocol_1=settings.allow_protocol_1)


def _relay(settings: RelayGunSettings, context: BuildContext) -> Any:
    from drivers.gun_relay import RelayGun

    return RelayGun(settings.port, pulse_s=settings.pulse_s, guard=settings.guard)


def register_real_kinds(registry: DeviceRegistry) -> None:
    registry.register("camera", OakCameraSettings, _oak)
    registry.register("camera", ReplayCameraSettings, _replay)
    registry.register("arm", URArmSettings, _ur)
    registry.register("gun", McuGunSettings, _mcu)
    registry.register("gun", RelayGunSettings, _relay)
