"""The one idiom every driver's connect shares: if setting up fails part-way, release what was opened.

A camera pipeline half-built, a serial port opened but the gun not answering, an RTDE client connected
but the dashboard refusing: each must be closed before the error propagates, or the device stays
locked until the process dies. ``__exit__`` is not called when ``__enter__`` raises, so drivers wrap
their set-up in this.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def released_on_failure(release: Callable[[], None]) -> Iterator[None]:
    """Run the block; if it raises anything (even KeyboardInterrupt), call ``release`` and re-raise."""
    try:
        yield
    except BaseException:
        release()
        raise
