"""The person at the cell, asked through the terminal: after a pause, after a protective stop, and about a
tie that a crash left unconfirmed. With no terminal (CI, scripts) nothing is assumed: the job stops."""

from __future__ import annotations

import sys

import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.prompt import Confirm

from cell.runner import UnattendedOperator


class ConsoleOperator:
    """Implements the runner's Operator and TieInspector by asking at the terminal."""

    def __init__(self, console: Console) -> None:
        self._console = console

    def continue_after_pause(self) -> bool:
        return bool(Confirm.ask("Paused, arm stopped. Continue the job? (no aborts it; --resume later)",
                                console=self._console, default=False))

    def confirm_unlock(self, reason: str) -> bool:
        self._console.print(f"[red]{reason}[/red]")
        return bool(Confirm.ask("Is the cell clear and safe, and may the protective stop be unlocked?",
                                console=self._console, default=False))

    def has_wire(self, position_mm: NDArray[np.float64]) -> bool:
        where = ", ".join(f"{v:.0f}" for v in np.asarray(position_mm, dtype=float))
        return bool(Confirm.ask(f"A tie at ({where}) mm was started but never confirmed. Is there wire on it?",
                                console=self._console))


def operator_for(console: Console) -> ConsoleOperator | UnattendedOperator:
    """Ask a person only when there is one at a terminal."""
    return ConsoleOperator(console) if sys.stdin.isatty() and console.is_terminal else UnattendedOperator()
