"""The wizard's terminal: what it prints and how it asks, and the person at the probe.

Kept apart from the wizard's logic so the same wizard runs interactively (``input()``), from a script
(tests pass an input function that answers from a list), and non-interactively (``--sim``: nothing is
asked; the sim operator plays the person at the probe).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

from rich.console import Console
from rich.markup import escape

from cell.wizard_ports import ProbeOperator as ProbeOperatorLike
from cell.wizard_ports import TouchRequest, WizardAborted


class ConsoleUI:
    """Prints through a rich ``Console`` and reads answers with ``input_fn`` (default ``input``).

    ``interactive`` False means nobody is there: ``ask`` is never called by the wizard in that mode
    (and raises if it is, rather than blocking on stdin).
    """

    def __init__(self, console: Console | None = None, input_fn: Callable[[str], str] | None = None,
                 interactive: bool = True) -> None:
        self.console = console or Console()
        self.input_fn = input_fn or input
        self.interactive = interactive

    def say(self, text: str = "", style: str | None = None) -> None:
        self.console.print(escape(text) if style is None else f"[{style}]{escape(text)}[/{style}]")

    def show(self, renderable: object) -> None:
        """Print a rich renderable (a table)."""
        self.console.print(renderable)

    def ask(self, prompt: str) -> str:
        """One answer, stripped and lower-cased. End of input counts as 'q' (abort), never as 'yes'.

        Raises:
            RuntimeError: called in non-interactive mode.
        """
        if not self.interactive:
            raise RuntimeError(f"the wizard asked {prompt!r} in non-interactive mode")
        self.console.print(f"[bold]{escape(prompt)}[/bold] ", end="")
        try:
            answer = self.input_fn("")
        except EOFError:
            return "q"
        return answer.strip().lower()


def scripted_input(answers: Iterable[str]) -> Callable[[str], str]:
    """An ``input``-like function answering from ``answers`` in order; EOFError when they run out."""
    it: Iterator[str] = iter(answers)

    def answer(_prompt: str) -> str:
        try:
            return next(it)
        except StopIteration:
            raise EOFError("scripted input exhausted") from None

    return answer


class TerminalOperator:
    """The person at the arm: the wizard names the point, they guide the probe to it and press Enter.

    Typing 'q' instead aborts the wizard (teach mode is left by the caller).
    """

    def __init__(self, ui: ConsoleUI) -> None:
        self.ui = ui

    def guide_probe(self, request: TouchRequest) -> None:
        count = f"[{request.index}/{request.total}] " if request.total else ""
        seen = "" if request.image_uv is None else (
            f" — seen at pixel ({request.image_uv[0]:.0f}, {request.image_uv[1]:.0f})")
        tip = "probe tip" if request.tool == "probe" else f"{request.tool}'s nose"
        self.ui.say(f"{count}Freedrive is on. Bring the {tip} to {request.label}{seen}.")
        if self.ui.ask("Press Enter when the tip rests on it (q aborts):") == "q":
            raise WizardAborted("aborted by the operator during a probe touch")


class GuidedThenConfirmed:
    """A probe operator made of two: ``mover`` brings the probe (the sim operator), then ``confirmer``
    (a ``TerminalOperator``) waits for Enter. Lets a person step through the sim wizard interactively,
    and lets tests drive the interactive path with scripted input."""

    def __init__(self, mover: ProbeOperatorLike, confirmer: TerminalOperator) -> None:
        self.mover = mover
        self.confirmer = confirmer

    def guide_probe(self, request: TouchRequest) -> None:
        self.mover.guide_probe(request)
        self.confirmer.guide_probe(request)
