"""The operator's view of a running job: how many ties of the whole job are done, with an estimate of how
long the rest will take.

On a terminal it is a live bar (rich); anywhere else (a log file, CI) it is one plain line per tie and
per placement of the base, so a log reads top to bottom. The job's total is known only once every
placement has been surveyed: until then it is estimated from the ties per placement so far, and shown
with "≈". The time left is
the wall time per tie in this part times the ties left. While the operator is asked something, the live
bar stops (``paused``), so the question is not drawn over.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


class RunProgress:
    """Receives the runner's progress events (a ``ProgressSink``) for a job of ``placements`` base placements
    (one, for a fixed base), of which ``ties_before`` ties were done by earlier parts."""

    def __init__(self, console: Console, placements: int, *, ties_before: int = 0, verbose: bool = False,
                 live: bool | None = None) -> None:
        self._console = console
        self._verbose = verbose
        self._live = console.is_terminal if live is None else live
        self._placements = placements
        self._placement: int | None = None
        self._placements_done = 0
        self._per_placement: list[int] = []
        self._planned_here = False
        self._queued = 0
        self._done = ties_before
        self._done_here = 0
        self._first_tie_at: float | None = None
        self._progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[count]}"),
                                  TextColumn("{task.fields[eta]}"), TimeElapsedColumn(), console=console,
                                  transient=False)
        self._task = self._progress.add_task("ties", total=None, count="", eta="")
        self._running = False

    def __enter__(self) -> RunProgress:
        if self._live:
            self._progress.start()
            self._running = True
        return self

    def __exit__(self, *exc: object) -> None:
        if self._running:
            self._progress.stop()
            self._running = False

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Stop drawing the live bar while the operator is asked something."""
        was_running = self._running
        if was_running:
            self._progress.stop()
            self._running = False
        try:
            yield
        finally:
            if was_running:
                self._progress.start()
                self._running = True

    # -- the runner's ProgressSink ------------------------------------------------------------------
    def placement_started(self, index: int, done_before: int) -> None:
        self._placement, self._placements_done, self._planned_here = index, done_before, False
        self._update()
        if not self._live:
            self._console.print(f"placement {index} ({done_before + 1} of {self._placements})", highlight=False)

    def ties_planned(self, count: int) -> None:
        self._queued, self._planned_here = count, True
        self._per_placement.append(count)
        self._update()

    def tie_done(self, text: str, ok: bool = True) -> None:
        now = time.monotonic()
        if self._first_tie_at is None:
            self._first_tie_at = now
        self._done += 1
        self._done_here += 1
        self._queued = max(0, self._queued - 1)
        self._update()
        if not self._live or self._verbose:
            self._say(f"{self.count_text()} {self.eta_text()}: {text}")

    def placement_done(self) -> None:
        self._placements_done += 1
        self._queued, self._planned_here = 0, False
        self._update()

    def note(self, text: str) -> None:
        if self._verbose:
            self._say(text)

    def warn(self, text: str) -> None:
        self._say(f"[yellow]warning:[/yellow] {escape(text)}", markup=True)

    # -- the figures -----------------------------------------------------------------------------------
    def total(self) -> tuple[int, bool]:
        """The job's ties (done, queued, and estimated for the placements not yet surveyed), and whether
        it is exact (every placement has been)."""
        seen = self._placements_done + (1 if self._planned_here else 0)
        unseen = max(0, self._placements - seen)
        if self._per_placement:
            mean = sum(self._per_placement) / len(self._per_placement)
        else:
            mean = self._done / self._placements_done if self._placements_done else 0.0
        return self._done + self._queued + round(mean * unseen), unseen == 0

    def count_text(self) -> str:
        total, exact = self.total()
        return f"ties {self._done}/{'' if exact else '≈'}{total}"

    def eta_text(self) -> str:
        total, _ = self.total()
        left = total - self._done
        if self._first_tie_at is None or self._done_here < 2 or left <= 0:
            return "ETA —" if left > 0 else "ETA 0:00"
        per_tie = (time.monotonic() - self._first_tie_at) / (self._done_here - 1)
        seconds = round(per_tie * left)
        return f"ETA {seconds // 60}:{seconds % 60:02d}"

    def _update(self) -> None:
        total, _ = self.total()
        where = ("" if self._placement is None
                 else f"placement {self._placement} ({self._placements_done}/{self._placements})")
        self._progress.update(self._task, total=max(total, 1), completed=self._done, description=where,
                              count=self.count_text(), eta=self.eta_text())

    def _say(self, text: str, markup: bool = False) -> None:
        if self._running:
            self._progress.console.print(text if markup else escape(text), highlight=False)
        else:
            self._console.print(text if markup else escape(text), highlight=False)
