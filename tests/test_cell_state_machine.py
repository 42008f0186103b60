"""The runner's state table: every state reachable, a fault reachable from every working state."""

from __future__ import annotations

from collections import deque

import pytest

from cell.state_machine import (
    ACTIVE_STATES,
    TERMINAL_STATES,
    TRANSITIONS,
    Event,
    State,
    StateMachine,
    TransitionError,
)


def _reachable_from(start: State) -> set[State]:
    seen, todo = {start}, deque([start])
    while todo:
        state = todo.popleft()
        for (source, _event), target in TRANSITIONS.items():
            if source == state and target not in seen:
                seen.add(target)
                todo.append(target)
    return seen


def test_every_state_is_reachable_from_idle() -> None:
    assert _reachable_from(State.IDLE) == set(State)


@pytest.mark.parametrize("state", [*ACTIVE_STATES, State.IDLE, State.PAUSED])
def test_a_fault_is_reachable_from_every_working_state(state: State) -> None:
    assert TRANSITIONS[(state, Event.FAULT)] is State.FAULT


@pytest.mark.parametrize("state", [s for s in State if s not in TERMINAL_STATES])
def test_every_non_terminal_state_can_end(state: State) -> None:
    assert _reachable_from(state) & set(TERMINAL_STATES)


@pytest.mark.parametrize("state", TERMINAL_STATES)
def test_terminal_states_accept_nothing(state: State) -> None:
    assert not [key for key in TRANSITIONS if key[0] == state]


def test_happy_path_walks_capture_to_done_and_logs_each_transition() -> None:
    log: list[str] = []
    machine = StateMachine([lambda t: log.append(f"{t.source.value}>{t.target.value}")])
    for event in (Event.LOCALIZE_BASE, Event.START, Event.CAPTURED, Event.STATION_SURVEYED, Event.CAPTURED,
                  Event.DETECTED, Event.ORDERED, Event.ARRIVED, Event.TIED, Event.ARRIVED, Event.TOUR_DONE,
                  Event.PLACE_BASE, Event.BASE_PLACED, Event.START, Event.CAPTURED, Event.DETECTED,
                  Event.NOTHING_TO_TIE, Event.MAT_DONE):
        machine.fire(event)
    assert machine.state is State.DONE and machine.finished
    assert log[:7] == ["idle>localize", "localize>capture", "capture>detect", "detect>capture", "capture>detect",
                       "detect>order", "order>move"]
    assert log[11:13] == ["next_grid>move_base", "move_base>localize"]
    assert len(log) == 18 == len(machine.history)


def test_unknown_pair_names_event_and_state() -> None:
    machine = StateMachine()
    with pytest.raises(TransitionError, match="'tied' is not allowed in state 'idle'"):
        machine.fire(Event.TIED)
    assert machine.state is State.IDLE


def test_fault_then_abort() -> None:
    machine = StateMachine()
    machine.fire(Event.START)
    machine.fire(Event.FAULT, "gun jammed")
    assert machine.state is State.FAULT
    machine.fire(Event.ABORT)
    assert machine.state is State.ABORTED
