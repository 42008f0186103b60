"""The job journal: each tie's state survives the process, and illegal steps are refused."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from cell.journal import Journal, JournalError
from cell.journal_chain import JournalDamaged
from cell.journal_records import FoundCrossing, TieState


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


# -- a journal that can't lie ---------------------------------------------------------------------------
def _live_journal(folder: Path, ties: int = 6) -> Journal:
    """A journal with a station of crossings and ``ties`` ties done, left open (its WAL not checkpointed)."""
    journal = Journal(folder, create=True, job_id="job-A")
    journal.plan_stations(2)
    ids = journal.record_station_detections(0, [FoundCrossing(np.array([10.0 * i, 0.0, 0.0]), 0.0, 0.9)
                                                for i in range(12)])
    for crossing_id in ids[:ties]:
        journal.begin_tie(crossing_id)
        journal.finish_tie(crossing_id, ok=True)
    return journal


def _crash_copy(src: Path, dst: Path) -> Path:
    """The folder as a killed process leaves it: database, write-ahead log and head, no checkpoint."""
    dst.mkdir()
    for name in ("journal.sqlite", "journal.sqlite-wal", "journal.head"):
        if (src / name).exists():
            shutil.copy2(src / name, dst / name)
    return dst


def test_a_reopened_journal_is_checked_and_trusted(tmp_path: Path) -> None:
    _live_journal(tmp_path / "a").close()
    journal = Journal(tmp_path / "a", create=False, job_id="job-A")
    assert journal.counts()["tied"] == 6 and journal.job_id == "job-A"


@pytest.mark.parametrize("keep_bytes", [40_000, 70_000])
def test_a_truncated_write_ahead_log_is_refused_not_trusted(tmp_path: Path, keep_bytes: int) -> None:
    live = _live_journal(tmp_path / "a", ties=12)
    crashed = _crash_copy(tmp_path / "a", tmp_path / "b")
    live.close()
    wal = crashed / "journal.sqlite-wal"
    assert wal.stat().st_size > keep_bytes
    with wal.open("r+b") as fh:
        fh.truncate(keep_bytes)
    with pytest.raises(JournalDamaged, match="lost"):
        Journal(crashed, create=False, job_id="job-A")


def test_garbage_in_the_write_ahead_log_is_refused(tmp_path: Path) -> None:
    live = _live_journal(tmp_path / "a", ties=12)
    crashed = _crash_copy(tmp_path / "a", tmp_path / "b")
    live.close()
    wal = crashed / "journal.sqlite-wal"
    with wal.open("r+b") as fh:
        fh.seek(wal.stat().st_size // 2)
        fh.write(np.random.default_rng(1).integers(0, 256, 8192, dtype=np.uint8).tobytes())
    with pytest.raises(JournalDamaged):
        Journal(crashed, create=False, job_id="job-A")


def test_a_journal_copied_from_another_job_is_refused(tmp_path: Path) -> None:
    _live_journal(tmp_path / "a").close()
    other = Journal(tmp_path / "b", create=True, job_id="job-B")
    other.plan_stations(2)
    other.close()
    shutil.copy2(tmp_path / "a" / "journal.sqlite", tmp_path / "b" / "journal.sqlite")
    with pytest.raises(JournalDamaged, match="can't be trusted"):
        Journal(tmp_path / "b", create=False, job_id="job-B")
    shutil.copy2(tmp_path / "a" / "journal.head", tmp_path / "b" / "journal.head")  # both files copied
    with pytest.raises(JournalDamaged, match="belongs to job job-A, this run folder to job job-B"):
        Journal(tmp_path / "b", create=False, job_id="job-B")


def test_an_edited_table_or_event_is_refused(tmp_path: Path) -> None:
    _live_journal(tmp_path / "a").close()
    db = sqlite3.connect(tmp_path / "a" / "journal.sqlite")
    db.execute("UPDATE crossings SET state = 'tied' WHERE id = 9")
    db.commit()
    db.close()
    with pytest.raises(JournalDamaged, match="crossings differ from its events"):
        Journal(tmp_path / "a", create=False, job_id="job-A")
    _live_journal(tmp_path / "b").close()
    db = sqlite3.connect(tmp_path / "b" / "journal.sqlite")
    changed = db.execute("UPDATE events SET payload = replace(payload, '\"tied\"', '\"failed\"') WHERE seq = "
                         "(SELECT max(seq) FROM events WHERE kind = 'move')").rowcount
    assert changed == 1
    db.commit()
    db.close()
    with pytest.raises(JournalDamaged, match="altered"):
        Journal(tmp_path / "b", create=False, job_id="job-A")


def test_a_missing_or_damaged_head_is_refused(tmp_path: Path) -> None:
    _live_journal(tmp_path / "a").close()
    (tmp_path / "a" / "journal.head").write_text("{garbage")
    with pytest.raises(JournalDamaged, match="damaged"):
        Journal(tmp_path / "a", create=False)
    (tmp_path / "a" / "journal.head").unlink()
    with pytest.raises(JournalDamaged, match="missing"):
        Journal(tmp_path / "a", create=False)


def test_a_crash_between_commit_and_anchor_is_accepted(tmp_path: Path) -> None:
    """The head is written after the commit: a kill in between leaves the journal one change ahead."""
    journal = _live_journal(tmp_path / "a")
    stale_head = (tmp_path / "a" / "journal.head").read_text()
    journal.begin_tie(journal.crossings(state=TieState.PLANNED)[0].id)
    journal.close()
    (tmp_path / "a" / "journal.head").write_text(stale_head)
    assert len(Journal(tmp_path / "a", create=False, job_id="job-A").crossings(state=TieState.STARTED)) == 1


def test_a_file_that_is_not_a_journal_is_refused(tmp_path: Path) -> None:
    _live_journal(tmp_path / "a").close()
    (tmp_path / "a" / "journal.sqlite").write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(JournalDamaged, match="not a readable journal"):
        Journal(tmp_path / "a", create=False)
