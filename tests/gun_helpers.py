"""Shared by the gun tests: a counter of the ties a firmware simulator really fired, and a child process
that pulses a relay (so a test can kill it mid-pulse).

    python -m tests.gun_helpers relay-pulse PORT PULSE_S GUARD

opens ``RelayGun(PORT, pulse_s=PULSE_S, guard=GUARD == "1")``, prints ``OPEN <guard pid>`` and
fires one tie when stdin says ``GO``, then prints ``DONE`` (or the error's class name).
"""

from __future__ import annotations

import sys


class Fires:
    """Counts ``on_fire`` calls: the number of physical ties."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self) -> None:
        self.count += 1


def _relay_pulse(port: str, pulse_s: float, guard: bool) -> int:
    from drivers.gun_relay import RelayGun

    with RelayGun(port, pulse_s=pulse_s, settle_s=0.0, guard=guard) as gun:
        guard_pid = gun._guard.pid if gun._guard is not None else 0
        print(f"OPEN {guard_pid}", flush=True)
        sys.stdin.readline()
        try:
            gun.tie()
        except Exception as exc:
            print(type(exc).__name__, flush=True)
            return 1
        print("DONE", flush=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "relay-pulse":
        sys.exit(_relay_pulse(sys.argv[2], float(sys.argv[3]), sys.argv[4] == "1"))
    sys.exit(__doc__)
