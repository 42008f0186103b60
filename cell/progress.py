"""The operator's live view of a run: one bar for the stations, one for the ties of the current station."""

from __future__ import annotations

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class RunProgress:
    """Receives the runner's progress events and renders them; also keeps a plain log when not a TTY."""

    def __init__(self, console: Console, stations: int, verbose: bool = False) -> None:
        self._console = console
        self._verbose = verbose
        self._progress = Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            console=console, transient=False,
        )
        self._stations = self._progress.add_task("stations", total=stations)
        self._ties = self._progress.add_task("ties at station", total=0)

    def __enter__(self) -> RunProgress:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()

    def station_started(self, index: int, done_before: int) -> None:
        self._progress.update(self._stations, completed=done_before, description=f"station {index}")
        self._progress.update(self._ties, total=0, completed=0, description=f"ties at station {index}")

    def ties_planned(self, count: int) -> None:
        self._progress.update(self._ties, total=count, completed=0)

    def tie_done(self, text: str) -> None:
        self._progress.advance(self._ties)
        if self._verbose:
            self._console.log(text)

    def station_done(self) -> None:
        self._progress.advance(self._stations)

    def note(self, text: str) -> None:
        if self._verbose:
            self._console.log(text)

    def warn(self, text: str) -> None:
        self._console.log(f"[yellow]{text}[/yellow]")
