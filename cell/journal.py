"""The job journal: an SQLite file in the run folder that records each tie before and after it fires.

A tie is written as ``started`` (and committed) before the gun is triggered, and as ``tied`` or ``failed``
after the gun answers. A process killed in between leaves the tie ``started``: on resume it is resolved
by inspection or by the operator, never silently repeated or dropped.

Every change is also an event in a hash chain anchored outside the database (``cell.journal_chain``), so
a journal that lost its last changes, was altered, or belongs to another job is refused on resume
instead of being trusted.

Only what must survive a power cut before the next thing happens is made durable on the spot (synced to
disk, and its head anchored): the start of a tie, before the gun fires, and the job's setup. Every other
change (a tie's result, a station's crossings, a skip) is committed at once but synced with the next
durable one, which costs one disk sync per tie instead of several. A power cut in between can lose only
such a tail, and the journal stays consistent without it: a tie whose result was lost is ``started``
and is inspected on resume; a station whose crossings were lost is captured again.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import time
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.journal_chain import GENESIS, Head, JournalDamaged, JournalError, event_hash, verify_chain
from cell.journal_records import FoundCrossing, JournalCrossing, TieState

SCHEMA_VERSION = 3
JOURNAL_FILE = "journal.sqlite"
FIRES_BEFORE = "gun_fires_before_last_tie"
"""Meta key: the crossing last started and the gun's fire count just before it."""
LOOK_BEFORE_TYING = "look_before_tying"
"""Meta key: the job lost its record of what it tied (its journal was set aside), so each crossing gets a
close look before it is tied."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS placements (
    idx INTEGER PRIMARY KEY,
    state TEXT NOT NULL CHECK (state IN ('pending', 'moving', 'arrived', 'localized', 'done')),
    T_mat_base TEXT NOT NULL DEFAULT '',
    note TEXT NOT NULL DEFAULT ''
);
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
    attempts INTEGER NOT NULL DEFAULT 0,
    updated_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY,
    kind TEXT NOT NULL,
    payload TEXT NOT NULL,
    hash TEXT NOT NULL
);
"""


class Journal:
    """Open the journal of one run folder: ``create`` a new one for job ``job_id``, or open an existing
    one, checked against its chain, its head and (if given) the run folder's ``job_id``.

    Raises:
        JournalError: no journal (or already one, when creating), another schema, or it can't be
            trusted (``JournalDamaged``, with the reason).
    """

    def __init__(self, run_dir: Path, create: bool, job_id: str | None = None) -> None:
        self.folder = Path(run_dir)
        self.path = self.folder / JOURNAL_FILE
        if not create and not self.path.exists():
            raise JournalError(f"{self.path}: no journal here; is {run_dir} a run folder?")
        if create and self.path.exists():
            raise JournalError(f"{self.path}: a journal already exists; use --resume to continue that job")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._seq, self._last_hash = 0, GENESIS
        self._synchronous = "FULL"
        self._unsynced = False
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            if create:
                self._create(job_id or str(uuid.uuid4()))
            else:
                self._verify(job_id)
        except sqlite3.DatabaseError as exc:
            raise JournalDamaged(f"{self.path} can't be trusted: not a readable journal ({exc})") from None
        self.job_id = str(self.get_meta("job_id"))

    def _create(self, job_id: str) -> None:
        with self._transaction():
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    self._db.execute(statement)
            self._set_meta("schema_version", SCHEMA_VERSION)
            self._set_meta("job_id", job_id)

    def _verify(self, job_id: str | None) -> None:
        version = self._db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        if version is None or json.loads(version[0]) != SCHEMA_VERSION:
            raise JournalError(f"{self.path}: journal schema {version and json.loads(version[0])!r}, this program "
                               f"reads {SCHEMA_VERSION}")
        events = self._db.execute("SELECT seq, kind, payload, hash FROM events ORDER BY seq").fetchall()
        try:
            replayed = verify_chain(events, Head.read(self.folder), job_id)
        except JournalDamaged as exc:
            raise JournalDamaged(f"{self.path} can't be trusted: {exc}") from None
        if replayed.meta != {k: json.loads(v) for k, v in self._db.execute("SELECT key, value FROM meta")}:
            raise JournalDamaged(f"{self.path} can't be trusted: its meta table differs from its events")
        if replayed.placements != {i: (s, T, n) for i, s, T, n in self._placement_rows()}:
            raise JournalDamaged(f"{self.path} can't be trusted: its placements differ from its events")
        if replayed.stations != self.station_states():
            raise JournalDamaged(f"{self.path} can't be trusted: its stations differ from its events")
        rows = self._db.execute("SELECT id, station, x_mm, y_mm, z_mm, yaw_rad, confidence, state, note, attempts "
                                "FROM crossings").fetchall()
        if replayed.crossings != {r[0]: tuple(r[1:]) for r in rows}:
            raise JournalDamaged(f"{self.path} can't be trusted: its crossings differ from its events")
        self._seq, self._last_hash = (events[-1][0], events[-1][3]) if events else (0, GENESIS)

    def close(self) -> None:
        """Sync what is not yet synced, anchor the head, and close."""
        if self._unsynced:
            self._db.execute("PRAGMA wal_checkpoint(FULL)")
            self._anchor_head()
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
        self._event("meta", {"key": key, "value": json.loads(json.dumps(value))})

    # -- placements --------------------------------------------------------------------------------
    def plan_placements(self, count: int) -> None:
        """The base placements of the job (a fixed base: one), pending until the base stands at each."""
        with self._transaction():
            known = {row[0] for row in self._placement_rows()}
            for i in range(count):
                if i not in known:
                    self._db.execute("INSERT INTO placements (idx, state) VALUES (?, 'pending')", (i,))
                    self._event("placement", {"idx": i, "state": "pending", "T": "", "note": ""})

    def placements(self) -> dict[int, tuple[str, NDArray[np.float64] | None, str]]:
        """By placement: its state, its measured ``T_mat_base`` (4x4, mm; None until localized), its note."""
        return {i: (state, np.array(json.loads(T)) if T else None, note)
                for i, state, T, note in self._placement_rows()}

    def set_placement(self, index: int, state: str, T_mat_base: NDArray[np.float64] | None = None,
                      note: str = "") -> None:
        """Move a placement on (moving, arrived, localized with its measured pose, done)."""
        T = "" if T_mat_base is None else json.dumps(np.asarray(T_mat_base, dtype=float).tolist())
        with self._transaction(durable=False):
            row = self._db.execute("SELECT T_mat_base, note FROM placements WHERE idx = ?", (index,)).fetchone()
            if row is None:
                raise JournalError(f"placement {index} is not in the journal")
            T, note = T or row[0], note or row[1]
            self._db.execute("UPDATE placements SET state = ?, T_mat_base = ?, note = ? WHERE idx = ?",
                             (state, T, note, index))
            self._event("placement", {"idx": index, "state": state, "T": T, "note": note})

    def _placement_rows(self) -> list[tuple[int, str, str, str]]:
        return self._db.execute("SELECT idx, state, T_mat_base, note FROM placements ORDER BY idx").fetchall()

    # -- stations ----------------------------------------------------------------------------------
    def plan_stations(self, count: int) -> None:
        with self._transaction():
            known = self.station_states()
            for i in range(count):
                if i not in known:
                    self._db.execute("INSERT INTO stations (idx, state) VALUES (?, 'pending')", (i,))
                    self._event("station", {"idx": i, "state": "pending"})

    def station_states(self) -> dict[int, str]:
        return dict(self._db.execute("SELECT idx, state FROM stations ORDER BY idx").fetchall())

    def mark_station(self, index: int, state: str) -> None:
        with self._transaction(durable=False):
            self._mark_station(index, state)

    def _mark_station(self, index: int, state: str) -> None:
        if self._db.execute("UPDATE stations SET state = ? WHERE idx = ?", (state, index)).rowcount != 1:
            raise JournalError(f"station {index} is not in the journal")
        self._event("station", {"idx": index, "state": state})

    # -- crossings ---------------------------------------------------------------------------------
    def add_crossings(self, station: int, crossings: Iterable[FoundCrossing]) -> list[int]:
        """Record newly found crossings (planned, or skipped with their reason); returns their ids."""
        with self._transaction():
            return self._insert_crossings(station, crossings)

    def _insert_crossings(self, station: int, crossings: Iterable[FoundCrossing]) -> list[int]:
        ids = []
        now = time.time()
        for c in crossings:
            owner = station if c.owner is None else c.owner
            x, y, z = (float(v) for v in c.position_mm)
            state = (TieState.TIED if c.already_tied else TieState.PLANNED if c.skip_reason is None
                     else TieState.SKIPPED)
            cur = self._db.execute(
                "INSERT INTO crossings (station, x_mm, y_mm, z_mm, yaw_rad, confidence, state, note, updated_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (owner, x, y, z, float(c.yaw_rad), float(c.confidence), state.value,
                 c.already_tied or c.skip_reason or c.note, now))
            ids.append(int(cur.lastrowid or 0))
            self._event("crossing", {"id": ids[-1], "station": owner, "x": x, "y": y, "z": z,
                                     "yaw": float(c.yaw_rad), "confidence": float(c.confidence),
                                     "state": state.value, "note": c.already_tied or c.skip_reason or c.note})
        return ids

    def record_station_detections(self, station: int, crossings: Iterable[FoundCrossing],
                                  refined: Iterable[tuple[int, FoundCrossing]] = ()) -> list[int]:
        """Add a station's new crossings, replace the estimates of the planned crossings it ``refined``
        (crossing id, its own sighting), and mark it captured, in one transaction (all or nothing)."""
        with self._transaction(durable=False):
            ids = self._insert_crossings(station, crossings)
            for crossing_id, sighting in refined:
                x, y, z = (float(v) for v in sighting.position_mm)
                changed = self._db.execute(
                    "UPDATE crossings SET x_mm = ?, y_mm = ?, z_mm = ?, yaw_rad = ?, confidence = ? "
                    "WHERE id = ? AND state = 'planned'",
                    (x, y, z, float(sighting.yaw_rad), float(sighting.confidence), crossing_id)).rowcount
                if changed == 1:
                    self._event("refine", {"id": crossing_id, "x": x, "y": y, "z": z, "yaw": float(sighting.yaw_rad),
                                           "confidence": float(sighting.confidence)})
            self._mark_station(station, "captured")
        return ids

    def crossings(self, station: int | None = None, state: TieState | None = None) -> list[JournalCrossing]:
        query = "SELECT id, station, x_mm, y_mm, z_mm, yaw_rad, confidence, state, note, attempts FROM crossings"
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
        return [JournalCrossing(r[0], r[1], np.array(r[2:5]), r[5], r[6], TieState(r[7]), r[8], r[9]) for r in rows]

    def known_positions(self) -> NDArray[np.float64]:
        rows = self._db.execute("SELECT x_mm, y_mm, z_mm FROM crossings ORDER BY id").fetchall()
        return np.array(rows, dtype=float).reshape(-1, 3)

    def begin_tie(self, crossing_id: int, gun_fires: int | None = None) -> None:
        """Commit ``started`` durably (with every change before it, and the gun's fire count just before
        it, when the gun counts) before the gun fires. Raises JournalError unless the tie was planned."""
        with self._transaction(durable=True):
            self._set_meta(FIRES_BEFORE, {"crossing": crossing_id, "fires": gun_fires})
            self._move_now(crossing_id, TieState.PLANNED, TieState.STARTED, "")

    def fires_before(self, crossing_id: int) -> int | None:
        """The gun's fire count just before it was triggered at this crossing (None: not known)."""
        last = self.get_meta(FIRES_BEFORE) or {}
        return last.get("fires") if last.get("crossing") == crossing_id else None

    def skip(self, crossing_id: int, note: str) -> None:
        """A planned crossing that must not be tied (outside the envelope, obstructed): say why."""
        self._move(crossing_id, TieState.PLANNED, TieState.SKIPPED, note)

    def finish_tie(self, crossing_id: int, ok: bool, note: str = "") -> None:
        self._move(crossing_id, TieState.STARTED, TieState.TIED if ok else TieState.FAILED, note)

    def found_tied(self, crossing_id: int, note: str) -> None:
        """A planned crossing a close look finds tied already (by an earlier job, or by this one before its
        journal was set aside): planned → tied, not tied again."""
        self._move(crossing_id, TieState.PLANNED, TieState.TIED, note)

    def doubt(self, crossing_id: int, note: str) -> None:
        """A tie recorded done whose wire a look back can't find (a misfire the gun did not report): tied →
        failed, so that it is offered again (or reported) like a failed tie."""
        self._move(crossing_id, TieState.TIED, TieState.FAILED, note)

    def retry(self, crossing_id: int, note: str) -> None:
        """Offer a failed tie again (the caller's policy decides how often): failed → planned."""
        self._move(crossing_id, TieState.FAILED, TieState.PLANNED, note)

    def resolve_unconfirmed(self, crossing_id: int, tied: bool, note: str) -> None:
        """Settle a tie left ``started``: tied (wire found) or back to planned (no wire)."""
        self._move(crossing_id, TieState.STARTED, TieState.TIED if tied else TieState.PLANNED, note)

    def hand_on(self, crossing_id: int, station: int, note: str) -> None:
        """A planned crossing this station's placement can't reach goes to ``station`` (of a later one)."""
        with self._transaction(durable=False):
            cur = self._db.execute(
                "UPDATE crossings SET station = ?, note = CASE WHEN note = '' THEN ? ELSE note || '; ' || ? END, "
                "updated_at = ? WHERE id = ? AND state = 'planned'", (station, note, note, time.time(), crossing_id))
            if cur.rowcount != 1:
                raise JournalError(f"crossing {crossing_id}: only a planned crossing can be handed on")
            note_now = self._db.execute("SELECT note FROM crossings WHERE id = ?", (crossing_id,)).fetchone()[0]
            self._event("hand_on", {"id": crossing_id, "station": station, "note": note_now})

    def counts(self) -> dict[str, int]:
        rows = self._db.execute("SELECT state, COUNT(*) FROM crossings GROUP BY state").fetchall()
        return {state.value: 0 for state in TieState} | dict(rows)

    def _move(self, crossing_id: int, expected: TieState, new: TieState, note: str, durable: bool = False) -> None:
        with self._transaction(durable):
            self._move_now(crossing_id, expected, new, note)

    def _move_now(self, crossing_id: int, expected: TieState, new: TieState, note: str) -> None:
        cur = self._db.execute(
            # Notes accumulate, so a crossing's history (e.g. "inspection found none", then tied) stays readable.
            "UPDATE crossings SET state = ?, note = CASE WHEN ? = '' THEN note WHEN note = '' THEN ? "
            "ELSE note || '; ' || ? END, attempts = attempts + ?, updated_at = ? WHERE id = ? AND state = ?",
            (new.value, note, note, note, int(new is TieState.STARTED), time.time(), crossing_id, expected.value))
        if cur.rowcount != 1:
            row = self._db.execute("SELECT state FROM crossings WHERE id = ?", (crossing_id,)).fetchone()
            found = row[0] if row else "no such crossing"
            raise JournalError(f"crossing {crossing_id}: expected state '{expected.value}' to become "
                               f"'{new.value}', found '{found}'")
        note_now = self._db.execute("SELECT note FROM crossings WHERE id = ?", (crossing_id,)).fetchone()[0]
        self._event("move", {"id": crossing_id, "from": expected.value, "to": new.value, "note": note_now})

    def _event(self, kind: str, payload: dict[str, Any]) -> None:
        """Append one event to the chain (inside the caller's transaction)."""
        seq = self._seq + 1
        digest = event_hash(self._last_hash, seq, kind, payload)
        self._db.execute("INSERT INTO events (seq, kind, payload, hash) VALUES (?, ?, ?, ?)",
                         (seq, kind, json.dumps(payload, sort_keys=True), digest))
        self._seq, self._last_hash = seq, digest

    @contextlib.contextmanager
    def _transaction(self, durable: bool = True) -> Iterator[None]:
        """One atomic change. A ``durable`` one is synced to disk with every change before it, and then the
        chain's head is anchored beside the database; any other is synced with the next durable one."""
        seq, last = self._seq, self._last_hash
        wanted = "FULL" if durable else "NORMAL"
        if self._synchronous != wanted:
            self._db.execute(f"PRAGMA synchronous={wanted}")
            self._synchronous = wanted
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self._db.execute("ROLLBACK")
            self._seq, self._last_hash = seq, last
            raise
        self._db.execute("COMMIT")
        if self._seq == seq:
            return
        if durable:
            self._anchor_head()
        else:
            self._unsynced = True

    def _anchor_head(self) -> None:
        job = self._db.execute("SELECT value FROM meta WHERE key = 'job_id'").fetchone()
        Head(json.loads(job[0]) if job else "", self._seq, self._last_hash).write(self.folder)
        self._unsynced = False
