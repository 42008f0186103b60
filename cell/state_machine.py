"""The runner's state machine, written as one table so that every legal step can be read in one place.

A job is a sequence of base placements (one, for a fixed base). At each: the base is placed (moved, by a
person or a rail) and localized on the mat; its camera stations are surveyed, every one captured and
its crossings found, before any is tied; then one tour ties what the placement reaches. The happy path
is place base -> localize -> capture -> detect -> (capture -> detect ...) -> order -> move -> tie ->
(move -> tie ...) -> next grid -> (the next placement ...) -> done.

Starting a job, moving on to the next placement and continuing a paused job follow one rule, decided by
what the journal holds for the first placement not done: ``place_base`` when the base is not yet there,
``localize_base`` when it is there but not yet measured, ``start`` when a station of it is not yet
surveyed, ``resume_station`` when every one is (plan what is left), and ``mat_done`` when every
placement is done. An operator can pause and continue; a device fault leads to FAULT, from which the
job is either continued after recovery or aborted. An unknown (state, event) pair is a programming error
and raises, naming both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum


class State(str, Enum):
    IDLE = "idle"
    MOVE_BASE = "move_base"
    LOCALIZE = "localize"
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
    PLACE_BASE = "place_base"            # the next placement's base is not there yet: move it
    BASE_PLACED = "base_placed"          # the base stands about where it was asked to
    LOCALIZE_BASE = "localize_base"      # the base stands there but where exactly is not yet measured
    START = "start"                      # a station of the placement is not yet surveyed: capture it
    RESUME_STATION = "resume_station"    # every station of the placement is surveyed: plan what is left
    CAPTURED = "captured"
    FRAME_REJECTED = "frame_rejected"    # the frame is stale, torn or biased: take another
    STATION_SURVEYED = "station_surveyed"  # this station's crossings are found; the next station's next
    DETECTED = "detected"                # the placement's survey is complete
    ORDERED = "ordered"                  # there are crossings to tie from this placement
    NOTHING_TO_TIE = "nothing_to_tie"
    ARRIVED = "arrived"                  # the gun is at the tie pose and still
    TIED = "tied"                        # a tie finished and more remain from this placement
    SKIPPED = "skipped"                  # a crossing can't be reached safely; on to the next one
    TOUR_DONE = "tour_done"              # the last crossing of the placement's tour is tied
    RETIE = "retie"                      # a look back found ties without wire: tie them again
    MAT_DONE = "mat_done"
    PAUSE = "pause"
    FAULT = "fault"
    RECOVERED = "recovered"
    ABORT = "abort"


ACTIVE_STATES = (State.MOVE_BASE, State.LOCALIZE, State.CAPTURE, State.DETECT, State.ORDER, State.MOVE,
                 State.TIE, State.NEXT_GRID)
TERMINAL_STATES = (State.DONE, State.ABORTED)
GO_ON: dict[Event, State] = {Event.PLACE_BASE: State.MOVE_BASE, Event.LOCALIZE_BASE: State.LOCALIZE,
                             Event.START: State.CAPTURE, Event.RESUME_STATION: State.ORDER, Event.MAT_DONE: State.DONE}
"""Where the one rule of going on leads: from IDLE and PAUSED anywhere; from NEXT_GRID to a base move or
the end; from LOCALIZE to the placement's survey or its tour."""

TRANSITIONS: dict[tuple[State, Event], State] = {
    **{(State.IDLE, e): s for e, s in GO_ON.items()},
    **{(State.PAUSED, e): s for e, s in GO_ON.items()},
    (State.NEXT_GRID, Event.PLACE_BASE): State.MOVE_BASE,  # a finished placement's next one is never there yet
    (State.NEXT_GRID, Event.MAT_DONE): State.DONE,
    (State.NEXT_GRID, Event.RETIE): State.ORDER,
    (State.MOVE_BASE, Event.BASE_PLACED): State.LOCALIZE,
    (State.LOCALIZE, Event.START): State.CAPTURE,
    (State.LOCALIZE, Event.RESUME_STATION): State.ORDER,
    (State.LOCALIZE, Event.FRAME_REJECTED): State.LOCALIZE,
    (State.CAPTURE, Event.CAPTURED): State.DETECT,
    (State.CAPTURE, Event.FRAME_REJECTED): State.CAPTURE,
    (State.DETECT, Event.FRAME_REJECTED): State.CAPTURE,
    (State.DETECT, Event.STATION_SURVEYED): State.CAPTURE,
    (State.DETECT, Event.DETECTED): State.ORDER,
    (State.ORDER, Event.ORDERED): State.MOVE,
    (State.ORDER, Event.NOTHING_TO_TIE): State.NEXT_GRID,
    (State.MOVE, Event.ARRIVED): State.TIE,
    (State.TIE, Event.TIED): State.MOVE,
    (State.MOVE, Event.SKIPPED): State.MOVE,
    (State.MOVE, Event.TOUR_DONE): State.NEXT_GRID,
    (State.TIE, Event.TOUR_DONE): State.NEXT_GRID,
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
