"""A simulated clock: sim devices advance it instead of sleeping, so a whole mat ties in seconds."""

from __future__ import annotations


class SimClock:
    """Monotonic simulated time in seconds."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now = float(start_s)

    def now(self) -> float:
        return self._now

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError(f"time cannot run backwards ({seconds} s)")
        self._now += float(seconds)
