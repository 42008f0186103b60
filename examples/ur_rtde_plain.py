"""Acceptance check using ur_rtde alone (nothing of this project): read the TCP pose, moveL 50 mm in +x,
read it again, and ask the dashboard for the robot mode.

    python -m mocks.ur_controller --host 127.0.0.5 &      # or a real robot's address
    python examples/ur_rtde_plain.py 127.0.0.5

Exits 0 when the pose moved by 50 mm (to 0.1 mm) and the dashboard said ``Robotmode: RUNNING``.
"""

from __future__ import annotations

import math
import sys
import time

import dashboard_client
import rtde_control
import rtde_receive


def wait_for_new_samples(receive: rtde_receive.RTDEReceiveInterface, count: int, timeout_s: float = 2.0) -> None:
    """Block until ``count`` new RTDE samples have arrived (so a read reflects what just happened)."""
    deadline = time.monotonic() + timeout_s
    last = receive.getTimestamp()
    while count > 0:
        if time.monotonic() > deadline:
            raise TimeoutError("no new RTDE samples")
        ts = receive.getTimestamp()
        if ts != last:
            last, count = ts, count - 1
        time.sleep(0.001)


def main(host: str) -> int:
    receive = rtde_receive.RTDEReceiveInterface(host)
    control = rtde_control.RTDEControlInterface(host)
    dashboard = dashboard_client.DashboardClient(host)
    dashboard.connect()
    try:
        before = receive.getActualTCPPose()
        target = list(before)
        target[0] += 0.050
        if not control.moveL(target, 0.25, 1.2):
            print("moveL failed", file=sys.stderr)
            return 1
        wait_for_new_samples(receive, 2)  # this stream may lag the control interface's by a sample
        after = receive.getActualTCPPose()
        moved_mm = 1000.0 * math.dist(before[:3], after[:3])
        mode = dashboard.robotmode()
        print(f"before {[round(v, 4) for v in before]}")
        print(f"after  {[round(v, 4) for v in after]}")
        print(f"moved {moved_mm:.3f} mm; dashboard: {mode}")
        ok = abs(moved_mm - 50.0) < 0.1 and abs(after[0] - target[0]) < 1e-4 and mode == "Robotmode: RUNNING"
        return 0 if ok else 1
    finally:
        control.stopScript()
        control.disconnect()
        receive.disconnect()
        dashboard.disconnect()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1]))
