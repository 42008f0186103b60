"""Why a journal can be trusted: every change is an event in a hash chain, anchored outside the database.

SQLite's own checks (``PRAGMA integrity_check``) pass on a journal that has silently lost its last
transactions (a truncated or garbled write-ahead log is dropped from the first bad frame on) or that was
copied in from another job; a resume would then tie again what was already tied. So each change of the
journal is also appended to an ``events`` table, each event hashing the one before it, and after every
commit the chain's head (job id, sequence number, hash) is written atomically to ``journal.head`` beside
the database. On resume the chain is recomputed, the tables are rebuilt from the events and compared,
and the head must be an event of the chain: a journal behind its head has lost changes, one with a
broken chain was altered, one with another job's id is someone else's.

A crash between the commit and the head's write leaves the journal one transaction ahead of its head:
that is accepted (the head is still an event of the chain).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration.atomic_file import write_json_atomically

HEAD_FILE = "journal.head"
GENESIS = "0" * 64


class JournalError(RuntimeError):
    """The journal is missing, of another version, belongs to a different job, or can't be trusted."""


class JournalDamaged(JournalError):
    """The journal can't be trusted: it lost changes, was altered, or belongs to another job."""


def event_hash(previous: str, seq: int, kind: str, payload: dict[str, Any]) -> str:
    """The hash of one event, chained to the one before it (SHA-256 over a canonical JSON form)."""
    body = json.dumps([previous, seq, kind, payload], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(body.encode()).hexdigest()


@dataclass(frozen=True)
class Head:
    """The chain's head as last anchored: which job, how many events, and the last event's hash."""

    job_id: str
    seq: int
    hash: str

    def write(self, folder: Path) -> None:
        write_json_atomically(Path(folder) / HEAD_FILE, {"job_id": self.job_id, "seq": self.seq, "hash": self.hash})

    @classmethod
    def read(cls, folder: Path) -> Head:
        """Raises JournalDamaged: the head file is missing or malformed."""
        path = Path(folder) / HEAD_FILE
        try:
            data = json.loads(path.read_text())
            return cls(str(data["job_id"]), int(data["seq"]), str(data["hash"]))
        except FileNotFoundError:
            raise JournalDamaged(f"{path} is missing: the journal's last changes can't be checked") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise JournalDamaged(f"{path} is damaged ({exc})") from None


@dataclass
class Replayed:
    """The journal's tables as its events say they should be."""

    meta: dict[str, Any] = field(default_factory=dict)
    placements: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    stations: dict[int, str] = field(default_factory=dict)
    crossings: dict[int, tuple[int, float, float, float, float, float, str, str, int]] = field(default_factory=dict)

    def apply(self, kind: str, p: dict[str, Any]) -> None:
        if kind == "meta":
            self.meta[p["key"]] = p["value"]
        elif kind == "placement":
            self.placements[int(p["idx"])] = (str(p["state"]), str(p["T"]), str(p["note"]))
        elif kind == "station":
            self.stations[int(p["idx"])] = str(p["state"])
        elif kind == "crossing":
            self.crossings[int(p["id"])] = (int(p["station"]), p["x"], p["y"], p["z"], p["yaw"], p["confidence"],
                                            p["state"], p["note"], 0)
        elif kind == "refine":
            station, _, _, _, _, _, state, note, attempts = self.crossings[int(p["id"])]
            self.crossings[int(p["id"])] = (station, p["x"], p["y"], p["z"], p["yaw"], p["confidence"], state, note,
                                            attempts)
        elif kind == "move":
            station, x, y, z, yaw, conf, state, _, attempts = self.crossings[int(p["id"])]
            if state != p["from"]:
                raise JournalDamaged(f"event moves crossing {p['id']} from '{p['from']}' but it was '{state}'")
            attempts += p["to"] == "started"
            self.crossings[int(p["id"])] = (station, x, y, z, yaw, conf, p["to"], p["note"], attempts)
        elif kind == "hand_on":
            _, x, y, z, yaw, conf, state, _, attempts = self.crossings[int(p["id"])]
            self.crossings[int(p["id"])] = (int(p["station"]), x, y, z, yaw, conf, state, p["note"], attempts)
        else:
            raise JournalDamaged(f"unknown event kind {kind!r}")


def verify_chain(events: list[tuple[int, str, str, str]], head: Head, job_id: str | None) -> Replayed:
    """Recompute the chain of ``events`` (seq, kind, payload JSON, hash) and replay it.

    Raises:
        JournalDamaged: a hash does not match, a sequence number is missing, the head is not an event of
            the chain (changes were lost), or the job id is not ``job_id``.
    """
    previous, replayed, hashes = GENESIS, Replayed(), {0: GENESIS}
    for expected_seq, (seq, kind, payload_text, stored) in enumerate(events, start=1):
        if seq != expected_seq:
            raise JournalDamaged(f"journal event {expected_seq} is missing (found {seq} next)")
        payload = json.loads(payload_text)
        if event_hash(previous, seq, kind, payload) != stored:
            raise JournalDamaged(f"journal event {seq} ({kind}) was altered: its hash does not match")
        replayed.apply(kind, payload)
        previous = hashes[seq] = stored
    if head.seq > len(events):
        raise JournalDamaged(f"the journal holds {len(events)} changes but {head.seq} were committed: its last "
                             f"{head.seq - len(events)} change(s) were lost")
    if hashes.get(head.seq) != head.hash:
        raise JournalDamaged(f"the journal's change {head.seq} is not the one that was committed")
    journal_job = replayed.meta.get("job_id")
    if journal_job != head.job_id:
        raise JournalDamaged(f"the journal belongs to job {journal_job}, its head to job {head.job_id}")
    if job_id is not None and journal_job != job_id:
        raise JournalDamaged(f"the journal belongs to job {journal_job}, this run folder to job {job_id}")
    return replayed
