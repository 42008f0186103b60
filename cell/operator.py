"""The person at the cell, asked through the terminal: after a pause, after a protective stop, and about a
tie that a crash left unconfirmed. With no terminal (CI, scripts) nothing is assumed: the job stops.

While a question waits for an answer, the live progress display is paused, so it does not draw over the
question."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from contextlib import AbstractContextManager

import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.prompt import Confirm

from cell.runner_ports import UnattendedOperator

Pause = Callable[[], AbstractContextManager[None]]
"""Returns a context that keeps the progress display still (``cell.progress.RunProgress.paused``)."""


class ConsoleOperator:
    """Implements the runner's Operator and TieInspector by asking at the terminal."""

    def __init__(self, console: Console, pause: Pause | None = None) -> None:
        self._console = console
        self._pause: Pause = pause or contextlib.nullcontext

    def continue_after_pause(self) -> bool:
        with self._pause():
            return bool(Confirm.ask("Paused, arm stopped. Continue the job? (no aborts it; --resume later)",
                                    console=self._console, default=False))

    def confirm_unlock(self, reason: str) -> bool:
        with self._pause():
            self._console.print(f"[red]{reason}[/red]")
            return bool(Confirm.ask("Is the cell clear and safe, and may the protective stop be unlocked?",
                                    console=self._console, default=False))

    def move_base(self, instruction: str) -> bool:
        with self._pause():
            self._console.print(f"[bold]{instruction}[/bold]")
            return bool(Confirm.ask("Is the base there, braked, and the cell clear?", console=self._console,
                                    default=False))

    def has_wire(self, position_mm: NDArray[np.float64], why: str) -> bool:
        where = ", ".join(f"{v:.0f}" for v in np.asarray(position_mm, dtype=float))
        with self._pause():
            return bool(Confirm.ask(f"The crossing at ({where}) mm: {why}. Is there wire on it?",
                                    console=self._console))


def operator_for(console: Console, pause: Pause | None = None) -> ConsoleOperator | UnattendedOperator:
    """Ask a person only when there is one at a terminal."""
    return ConsoleOperator(console, pause) if sys.stdin.isatty() and console.is_terminal else UnattendedOperator()
