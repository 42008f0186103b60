"""Work that must be done but need not hold the cell up: writing the record of a job (capture folders,
the rerun recording) while the arm moves on.

A tie cycle has no slack for software: every millisecond the runner spends encoding a JPEG or writing a
PNG between two moves is a millisecond the arm stands still. So the runner hands such work to one worker
thread, in order, and goes on. Nothing safety-relevant goes this way: the journal, every device command
and every check stay on the runner's thread. The worker's queue is bounded (a slow disk slows the job
down rather than filling memory); ``close`` waits for the queue to drain and re-raises the first error
the worker met (a bug or a full disk must not pass unnoticed), so whatever the job recorded is on disk
once it ends, however it ends.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cell.runner_ports import DetectionRecord, Recorder, TieRecord
from motion.waypoint import Waypoint
from vision.capture import Capture

QUEUE_DEPTH = 64
"""Tasks waiting at most; a full queue makes the runner wait (about ten stations' captures)."""


class BackgroundWorkError(RuntimeError):
    """The worker failed at a task (the job's record is incomplete); raised when the work is closed."""


class Background:
    """One worker thread running submitted calls in order."""

    def __init__(self, name: str = "rebar-cell-record") -> None:
        self._queue: queue.Queue[tuple[Callable[..., Any], tuple[Any, ...]] | None] = queue.Queue(QUEUE_DEPTH)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on the worker after everything submitted before it."""
        if not self._thread.is_alive():
            raise BackgroundWorkError("the background worker is closed")
        self._queue.put((fn, args))

    def close(self) -> None:
        """Wait for every task to finish. Raises BackgroundWorkError: a task failed."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        if self._error is not None:
            error, self._error = self._error, None
            raise BackgroundWorkError(f"recording the job failed: {type(error).__name__}: {error}") from error

    def __enter__(self) -> Background:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _work(self) -> None:
        while (task := self._queue.get()) is not None:
            if self._error is not None:
                continue  # after a failure, drain without running: the record is broken already
            fn, args = task
            try:
                fn(*args)
            except BaseException as exc:  # kept for close(), which re-raises it on the job's thread
                self._error = exc


class StampedRecorder(Recorder, Protocol):
    """What a recorder must offer to be written to in the background: each entry stamped with the job
    clock's reading taken when the runner logged it, not when the worker gets to it."""

    def stamp(self, now_s: float) -> None: ...


class BackgroundRecorder:
    """A runner Recorder that logs to ``inner`` on ``work``'s thread, each entry stamped with ``now()`` at
    the call."""

    def __init__(self, inner: StampedRecorder, work: Background, now: Callable[[], float]) -> None:
        self._inner, self._work, self._now = inner, work, now

    def _later(self, method: Callable[..., None], *args: Any) -> None:
        self._work.submit(self._stamped, self._now(), method, args)

    def _stamped(self, now_s: float, method: Callable[..., None], args: tuple[Any, ...]) -> None:
        self._inner.stamp(now_s)
        method(*args)

    def transition(self, text: str) -> None:
        self._later(self._inner.transition, text)

    def event(self, text: str, level: str = "INFO") -> None:
        self._later(self._inner.event, text, level)

    def capture(self, station: int, capture: Capture, folder: Path, depth: bool = True) -> None:
        self._later(self._inner.capture, station, capture, folder, depth)

    def detections(self, record: DetectionRecord) -> None:
        self._later(self._inner.detections, record)

    def plan(self, station: int, points_base_mm: NDArray[np.float64]) -> None:
        self._later(self._inner.plan, station, np.array(points_base_mm, dtype=float))

    def arm_path(self, waypoints: Sequence[Waypoint]) -> None:
        self._later(self._inner.arm_path, list(waypoints))

    def arm_pose(self, T_base_flange: NDArray[np.float64]) -> None:
        self._later(self._inner.arm_pose, np.array(T_base_flange, dtype=float))

    def gun_fired(self, crossing_id: int) -> None:
        self._later(self._inner.gun_fired, crossing_id)

    def tie(self, record: TieRecord) -> None:
        self._later(self._inner.tie, record)

    def skipped(self, crossing_id: int, reason: str) -> None:
        self._later(self._inner.skipped, crossing_id, reason)

    def base_placed(self, placement: int, T_mat_base: NDArray[np.float64], note: str) -> None:
        self._later(self._inner.base_placed, placement, np.array(T_mat_base, dtype=float), note)
