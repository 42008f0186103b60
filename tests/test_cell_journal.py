"""The job journal: each tie's state survives the process, and illegal steps are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cell.journal import FoundCrossing, Journal, JournalError, TieState


def _journal(tmp_path: Path) -> Journal:
    journal = Journal(tmp_path, create=True)
    journal.plan_stations(2)
    return journal


def test_tie_lifecycle_persists_across_reopen(tmp_path: Path) -> None:
    journal = _journal(tmp_path)
    ids = journal.record_station_detections(0, [FoundCrossing(np.array([1.0, 2.0, 3.0]), 0.5, 0.9),
                                                FoundCrossing(np.array([4.0, 5.0, 6.0]), 0.1, 0.8),
                                                FoundCrossing(np.array([7.0, 8.0, 9.0]), 0.1, 0.8, "clutter")])
    journal.begin_tie(ids[0])
    journal.finish_tie(ids[0], ok=True)
    journal.begin_tie(ids[1])
    journal.close()

    reopened = Journal(tmp_path, create=False)
    assert reopened.station_states() == {0: "captured", 1: "pending"}
    assert reopened.counts() == {"planned": 0, "started": 1, "tied": 1, "failed": 0, "skipped": 1}
    assert reopened.crossings(state=TieState.SKIPPED)[0].note == "clutter"
    started = reopened.crossings(state=TieState.STARTED)
    assert [c.id for c in started] == [ids[1]]
    np.testing.assert_allclose(started[0].position_mm, [4.0, 5.0, 6.0])


def test_a_tie_cannot_start_twice(tmp_path: Path) -> None:
    journal = _journal(tmp_path)
    (cid,) = journal.add_crossings(0, [FoundCrossing(np.zeros(3), 0.0, 1.0)])
    journal.begin_tie(cid)
    with pytest.raises(JournalError, match="expected state 'planned'.*found 'started'"):
        journal.begin_tie(cid)


def test_unconfirmed_tie_is_resolved_by_inspection(tmp_path: Path) -> None:
    journal = _journal(tmp_path)
    a, b = journal.add_crossings(0, [FoundCrossing(np.zeros(3), 0.0, 1.0), FoundCrossing(np.ones(3), 0.0, 1.0)])
    journal.begin_tie(a)
    journal.begin_tie(b)
    journal.resolve_unconfirmed(a, tied=True, note="wire found")
    journal.resolve_unconfirmed(b, tied=False, note="no wire")
    states = {c.id: c.state for c in journal.crossings()}
    assert states == {a: TieState.TIED, b: TieState.PLANNED}
    journal.begin_tie(b)
    journal.finish_tie(b, ok=True, note="DONE 812 ms")
    assert journal.crossings(state=TieState.TIED)[-1].note == "no wire; DONE 812 ms"  # the history is kept


def test_new_job_refuses_an_existing_journal_and_resume_needs_one(tmp_path: Path) -> None:
    _journal(tmp_path).close()
    with pytest.raises(JournalError, match="already exists"):
        Journal(tmp_path, create=True)
    with pytest.raises(JournalError, match="no journal here"):
        Journal(tmp_path / "elsewhere", create=False)
