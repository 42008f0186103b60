"""ur_rtde's contact detection on the fake controller's robot (``startContactDetection`` /
``readContactDetection`` / ``stopContactDetection``): an armed watch makes a linear motion end on the
contact surface (``mocks.ur_controller.contact``), detected when the touch is, and restores the
untouched motion if it is stopped first. Times: simulated s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mocks.ur_controller.contact import find_touch, touch_legs
from mocks.ur_controller.model_state import ContactWatch, ModelState
from mocks.ur_controller.motion import Motion, TrajectoryLeg


class ContactDetection(ModelState):
    """The robot state with ur_rtde's contact watch. Every public method takes the lock."""

    # ----- contact detection (ur_rtde's startContactDetection / readContactDetection / stop...) -------------
    def _watch_for_contact(self, t: float) -> None:
        """Make the motion just set end on the contact surface if the armed watch would see a contact
        (callers hold the lock). A contact already detected stays detected."""
        watch, motion, surface = self._contact, self._motion, self.config.contact_surface
        if watch is None or not watch.armed or surface is None:
            return
        if watch.detected_at is not None and watch.detected_at <= t:
            return
        watch.detected_at, watch.step_back, watch.untouched = None, 0, None
        if motion is None or len(motion.legs) != 1 or not isinstance(motion.legs[0], TrajectoryLeg):
            return  # joint moves are not checked against the surface
        trajectory = motion.legs[0].trajectory
        touch = find_touch(trajectory, surface, self._touch_rng, t_from=max(t - motion.t0, 0.0))
        if touch is None:
            return
        watch.untouched = motion
        watch.detected_at = motion.t0 + touch.t_detect
        watch.step_back = touch.step_back
        self._motion = Motion(touch_legs(trajectory, touch, surface, self._touch_rng), motion.t0,
                              motion.T_flange_tcp, motion.kind + "+contact")
        self.log.append(f"contact ahead at {np.round(touch.p_entry, 2).tolist()} mm, detected at "
                        f"t={watch.detected_at:.3f} s")

    def start_contact_detection(self) -> bool:
        """Arm the watch (a new one replaces the old); False on a controller without it (before 5.4)."""
        with self.lock:
            self._invalidate()
            if not self.config.supports_contact:
                self.log.append(f"contact detection needs PolyScope 5.4 or later, not "
                                f"{self.config.polyscope_version}: the script has no tool_contact")
                return False
            t = self.now()
            self._advance(t)
            if self._contact is not None and self._contact.untouched is not None and self._contact.armed:
                self._motion = self._contact.untouched
            self._contact = ContactWatch()
            self._watch_for_contact(t)
            self.log.append("contact detection started")
            return True

    def read_contact_detection(self) -> int:
        """The watch's step-back count: > 0 once a contact was detected, else 0."""
        with self.lock:
            t = self.now()
            self._advance(t)
            watch = self._contact
            if watch is None or watch.detected_at is None or t < watch.detected_at:
                return 0
            return watch.step_back

    def stop_contact_detection(self) -> int:
        """Disarm the watch; returns what ``read_contact_detection`` would. A contact that has not
        happened yet no longer ends the motion."""
        with self.lock:
            self._invalidate()
            result = self.read_contact_detection()
            watch = self._contact
            if watch is not None and watch.armed and watch.untouched is not None and result == 0:
                self._motion = watch.untouched
            if watch is not None:
                watch.armed = False
            self.log.append(f"contact detection stopped (step back {result})")
            return result

    def contact_state(self) -> dict[str, Any]:
        """The watch for the fault port's ``state``: armed, detected, and when (simulated s)."""
        with self.lock:
            watch = self._contact
            if watch is None:
                return {"armed": False, "detected": False}
            return {"armed": watch.armed, "detected": self.read_contact_detection() > 0,
                    "detected_at": watch.detected_at, "step_back": watch.step_back}


__all__ = ["ContactDetection"]
