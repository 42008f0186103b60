"""Stopping a job on SIGTERM and SIGHUP as cleanly as on Ctrl-C, but without asking anyone.

A service manager stops a job with SIGTERM, a closed terminal sends SIGHUP. Either raises
``JobTerminated`` in the main thread, wherever the job is: the runner stops the arm, switches the gun
off and leaves the journal as its last committed step made it (a transaction in progress rolls back),
then the job ends "aborted" with the command to resume it. SIGINT stays Ctrl-C: a pause the operator
answers. SIGKILL can't be caught: the journal's protocol (a tie committed as started before the gun
fires) is what covers it.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType


class JobTerminated(BaseException):
    """A termination signal arrived; ``signal_name`` says which. A BaseException, like KeyboardInterrupt,
    so that no ``except Exception`` on the way swallows it."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(f"terminated by {signal_name}")
        self.signal_name = signal_name


TERMINATING = (signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def terminate_on_signals() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into ``JobTerminated`` for the duration (main thread only; elsewhere a
    no-op, since Python delivers signals to the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise JobTerminated(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in TERMINATING}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
