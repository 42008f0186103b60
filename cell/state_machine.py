"""The runner's state machine, written as one table so that every legal step can be read in one place.

The happy path is capture -> detect -> order -> move -> tie -> (move -> tie ...) -> next grid -> capture
... -> done. An operator can pause and continue; a device fault leads to FAULT, from which the job is
either continued after recovery or aborted. Starting a job, moving on to the next station and
continuing a paused job follow one rule, decided by what the journal holds for the next station that
is not done: ``start`` when its crossings are not yet known (capture it), ``resume_station`` when they
are (re-plan what is left), and ``mat_done`` when every station is. An unknown (state, event) pair is
a programming error and raises, naming both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum


class State(str, Enum):
    IDLE = "idle"
    CAPTURE = "capture"
    DETECT = "detect"
    ORDER = "order"
    MOVE = "move"
    TIE = "tie"
    NEXT_GRID = "next_grid"
    DONE = "done"
    PAUSED = "paused"
    FAULT = "fault"
    ABORTED = "aborted"


class Event(str, Enum):
    START = "start"                      # the next station's crossings are not known yet: capture it
    RESUME_STATION = "resume_station"    # the next station's crossings are known: plan what is left
    CAPTURED = "captured"
    FRAME_REJECTED = "frame_rejected"    # the frame is stale, torn or biased: take another
    DETECTED = "detected"
    ORDERED = "ordered"                  # there are crossings to tie at this station
    NOTHING_TO_TIE = "nothing_to_tie"
    ARRIVED = "arrived"                  # the gun is at the tie pose and still
    TIED = "tied"                        # a tie finished and more remain at this station
    SKIPPED = "skipped"                  # a crossing can't be reached safely; on to the next one
    STATION_CLEARED = "station_cleared"  # the last crossing of the station is tied
    MAT_DONE = "mat_done"
    PAUSE = "pause"
    FAULT = "fault"
    RECOVERED = "recovered"
    ABORT = "abort"


ACTIVE_STATES = (State.CAPTURE, State.DETECT, State.ORDER, State.MOVE, State.TIE, State.NEXT_GRID)
TERMINAL_STATES = (State.DONE, State.ABORTED)

TRANSITIONS: dict[tuple[State, Event], State] = {
    (State.IDLE, Event.START): State.CAPTURE,
    (State.IDLE, Event.RESUME_STATION): State.ORDER,
    (State.IDLE, Event.MAT_DONE): State.DONE,
    (State.CAPTURE, Event.CAPTURED): State.DETECT,
    (State.CAPTURE, Event.FRAME_REJECTED): State.CAPTURE,
    (State.DETECT, Event.FRAME_REJECTED): State.CAPTURE,
    (State.DETECT, Event.DETECTED): State.ORDER,
    (State.ORDER, Event.ORDERED): State.MOVE,
    (State.ORDER, Event.NOTHING_TO_TIE): State.NEXT_GRID,
    (State.MOVE, Event.ARRIVED): State.TIE,
    (State.TIE, Event.TIED): State.MOVE,
    (State.MOVE, Event.SKIPPED): State.MOVE,
    (State.MOVE, Event.STATION_CLEARED): State.NEXT_GRID,
    (State.TIE, Event.STATION_CLEARED): State.NEXT_GRID,
    (State.NEXT_GRID, Event.START): State.CAPTURE,
    (State.NEXT_GRID, Event.RESUME_STATION): State.ORDER,
    (State.NEXT_GRID, Event.MAT_DONE): State.DONE,
    (State.PAUSED, Event.START): State.CAPTURE,
    (State.PAUSED, Event.RESUME_STATION): State.ORDER,
    (State.PAUSED, Event.MAT_DONE): State.DONE,
    (State.PAUSED, Event.ABORT): State.ABORTED,
    (State.FAULT, Event.RECOVERED): State.PAUSED,
    (State.FAULT, Event.ABORT): State.ABORTED,
    (State.IDLE, Event.ABORT): State.ABORTED,
    **{(s, Event.PAUSE): State.PAUSED for s in ACTIVE_STATES},
    **{(s, Event.FAULT): State.FAULT for s in (*ACTIVE_STATES, State.IDLE, State.PAUSED)},
    **{(s, Event.ABORT): State.ABORTED for s in ACTIVE_STATES},
}


class TransitionError(RuntimeError):
    """An event arrived that the current state does not accept."""

    def __init__(self, state: State, event: Event) -> None:
        allowed = sorted(e.value for (s, e) in TRANSITIONS if s == state)
        super().__init__(
            f"event '{event.value}' is not allowed in state '{state.value}' (allowed: {', '.join(allowed) or 'none'})"
        )
        self.state = state
        self.event = event


@dataclass(frozen=True)
class Transition:
    source: State
    event: Event
    target: State
    detail: str


class StateMachine:
    """Holds the current state; ``fire`` moves it by the table and tells every listener."""

    def __init__(self, listeners: list[Callable[[Transition], None]] | None = None) -> None:
        self.state = State.IDLE
        self.history: list[Transition] = []
        self._listeners = list(listeners or [])

    def add_listener(self, listener: Callable[[Transition], None]) -> None:
        self._listeners.append(listener)

    def fire(self, event: Event, detail: str = "") -> State:
        """Apply ``event``. Raises TransitionError if the current state does not accept it."""
        target = TRANSITIONS.get((self.state, event))
        if target is None:
            raise TransitionError(self.state, event)
        transition = Transition(self.state, event, target, detail)
        self.state = target
        self.history.append(transition)
        for listener in self._listeners:
            listener(transition)
        return target

    @property
    def finished(self) -> bool:
        return self.state in TERMINAL_STATES
