"""The job journal: an SQLite file in the run folder that records each tie before and after it fires.

A tie is written as ``started`` (and committed) before the gun is triggered, and as ``tied`` or ``failed``
after the gun answers. A process killed in between leaves the tie ``started``: on resume it is resolved
by inspection or by the operator, never silently repeated or dropped.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

SCHEMA_VERSION = 1
JOURNAL_FILE = "journal.sqlite"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS stations (
    idx INTEGER PRIMARY KEY,
    state TEXT NOT NULL CHECK (state IN ('pending', 'captured', 'done'))
);
CREATE TABLE IF NOT EXISTS crossings (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station INTEGER NOT NULL REFERENCES stations(idx),
    x_mm REAL NOT NULL, y_mm REAL NOT NULL, z_mm REAL NOT NULL,
    yaw_rad REAL NOT NULL,
    confidence REAL NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('planned', 'started', 'tied', 'failed', 'skipped')),
    note TEXT NOT NULL DEFAULT '',
    updated_at REAL NOT NULL
);
"""


class JournalError(RuntimeError):
    """The journal is missing, of another version, or belongs to a different job."""


class TieState(str, Enum):
    PLANNED = "planned"
    STARTED = "started"
    TIED = "tied"
    FAILED = "failed"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class FoundCrossing:
    """A crossing as a station found it: tie point (base, mm), bar yaw (rad), confidence, and why it
    must not be tied (None if it should be)."""

    position_mm: NDArray[np.float64]
    yaw_rad: float
    confidence: float
    skip_reason: str | None = None


@dataclass(frozen=True)
class JournalCrossing:
    """A crossing the job knows about: tie point (base frame, mm), gun yaw (rad), and its tie state."""

    id: int
    station: int
    position_mm: NDArray[np.float64]
    yaw_rad: float
    confidence: float
    state: TieState
    note: str


class Journal:
    """Open (creating if asked) the journal of one run folder."""

    def __init__(self, run_dir: Path, create: bool) -> None:
        self.path = Path(run_dir) / JOURNAL_FILE
        if not create and not self.path.exists():
            raise JournalError(f"{self.path}: no journal here; is {run_dir} a run folder?")
        if create and self.path.exists():
            raise JournalError(f"{self.path}: a journal already exists; use --resume to continue that job")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        if create:
            with self._transaction():
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        self._db.execute(statement)
                self._set_meta("schema_version", SCHEMA_VERSION)
        version = self.get_meta("schema_version")
        if version != SCHEMA_VERSION:
            raise JournalError(f"{self.path}: journal schema {version!r}, this program reads {SCHEMA_VERSION}")

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- meta --------------------------------------------------------------------------------------
    def get_meta(self, key: str) -> Any:
        row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else json.loads(row[0])

    def set_meta(self, key: str, value: Any) -> None:
        with self._transaction():
            self._set_meta(key, value)

    def _set_meta(self, key: str, value: Any) -> None:
        self._db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, json.dumps(value)))

    # -- stations ----------------------------------------------------------------------------------
    def plan_stations(self, count: int) -> None:
        with self._transaction():
            self._db.executemany("INSERT OR IGNORE INTO stations (idx, state) VALUES (?, 'pending')",
                                 [(i,) for i in range(count)])

    def station_states(self) -> dict[int, str]:
        return dict(self._db.execute("SELECT idx, state FROM stations ORDER BY idx").fetchall())

    def mark_station(self, index: int, state: str) -> None:
        with self._transaction():
            self._db.execute("UPDATE stations SET state = ? WHERE idx = ?", (state, index))

    # -- crossings ---------------------------------------------------------------------------------
    def add_crossings(self, station: int, crossings: Iterable[FoundCrossing]) -> list[int]:
        """Record newly found crossings (planned, or skipped with their reason); returns their ids."""
        with self._transaction():
            return self._insert_crossings(station, crossings)

    def _insert_crossings(self, station: int, crossings: Iterable[FoundCrossing]) -> list[int]:
        ids = []
        now = time.time()
        for c in crossings:
            x, y, z = (float(v) for v in c.position_mm)
            state = TieState.PLANNED if c.skip_reason is None else TieState.SKIPPED
            cur = self._db.execute(
                "INSERT INTO crossings (station, x_mm, y_mm, z_mm, yaw_rad, confidence, state, note, updated_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (station, x, y, z, float(c.yaw_rad), float(c.confidence), state.value, c.skip_reason or "", now))
            ids.append(int(cur.lastrowid or 0))
        return ids

    def record_station_detections(self, station: int, crossings: Iterable[FoundCrossing]) -> list[int]:
        """Add a station's new crossings and mark it captured, in one transaction (all or nothing)."""
        with self._transaction():
            ids = self._insert_crossings(station, crossings)
            self._db.execute("UPDATE stations SET state = 'captured' WHERE idx = ?", (station,))
        return ids

    def crossings(self, station: int | None = None, state: TieState | None = None) -> list[JournalCrossing]:
        query = "SELECT id, station, x_mm, y_mm, z_mm, yaw_rad, confidence, state, note FROM crossings"
        clauses: list[str] = []
        args: list[object] = []
        if station is not None:
            clauses.append("station = ?")
            args.append(station)
        if state is not None:
            clauses.append("state = ?")
            args.append(state.value)
        if clauses:
            query += " WHERE " + " AND ".join(clauses)
        rows = self._db.execute(query + " ORDER BY id", args).fetchall()
        return [JournalCrossing(r[0], r[1], np.array(r[2:5]), r[5], r[6], TieState(r[7]), r[8]) for r in rows]

    def known_positions(self) -> NDArray[np.float64]:
        rows = self._db.execute("SELECT x_mm, y_mm, z_mm FROM crossings ORDER BY id").fetchall()
        return np.array(rows, dtype=float).reshape(-1, 3)

    def begin_tie(self, crossing_id: int) -> None:
        """Commit ``started`` before the gun fires. Raises JournalError unless the tie was planned."""
        self._move(crossing_id, TieState.PLANNED, TieState.STARTED, "")

    def skip(self, crossing_id: int, note: str) -> None:
        """A planned crossing that must not be tied (outside the envelope, obstructed): say why."""
        self._move(crossing_id, TieState.PLANNED, TieState.SKIPPED, note)

    def finish_tie(self, crossing_id: int, ok: bool, note: str = "") -> None:
        self._move(crossing_id, TieState.STARTED, TieState.TIED if ok else TieState.FAILED, note)

    def resolve_unconfirmed(self, crossing_id: int, tied: bool, note: str) -> None:
        """Settle a tie left ``started``: tied (wire found) or back to planned (no wire)."""
        self._move(crossing_id, TieState.STARTED, TieState.TIED if tied else TieState.PLANNED, note)

    def counts(self) -> dict[str, int]:
        rows = self._db.execute("SELECT state, COUNT(*) FROM crossings GROUP BY state").fetchall()
        return {state.value: 0 for state in TieState} | dict(rows)

    def _move(self, crossing_id: int, expected: TieState, new: TieState, note: str) -> None:
        with self._transaction():
            cur = self._db.execute(
                # Notes accumulate, so a crossing's history (e.g. "inspection found none", then tied) stays readable.
                "UPDATE crossings SET state = ?, note = CASE WHEN ? = '' THEN note WHEN note = '' THEN ? "
                "ELSE note || '; ' || ? END, updated_at = ? WHERE id = ? AND state = ?",
                (new.value, note, note, note, time.time(), crossing_id, expected.value))
            if cur.rowcount != 1:
                row = self._db.execute("SELECT state FROM crossings WHERE id = ?", (crossing_id,)).fetchone()
                found = row[0] if row else "no such crossing"
                raise JournalError(f"crossing {crossing_id}: expected state '{expected.value}' to become "
                                   f"'{new.value}', found '{found}'")

    def _transaction(self) -> _Transaction:
        return _Transaction(self._db)


class _Transaction:
    def __init__(self, db: sqlite3.Connection) -> None:
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self._db.execute("ROLLBACK" if exc_type else "COMMIT")
