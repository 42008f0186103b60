"""A run folder: where one job keeps its identity (the job id and the configuration it started with), its
journal and everything it records; made whole or not at all, and checked before a resume trusts it."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from calibration.atomic_file import write_json_atomically
from cell.config import CellConfig
from cell.journal import JOURNAL_FILE, LOOK_BEFORE_TYING, Journal
from cell.journal_chain import HEAD_FILE
from cell.journal_records import TieState
from cell.run_context import MAX_TIE_ATTEMPTS

RUN_FILE = "run.json"
"""The run folder's identity: the job id and the configuration the job started with."""


class RunFolderError(RuntimeError):
    """The run folder can't be used: it exists for a new job, or lacks what a resume needs."""


class NothingToResume(RuntimeError):
    """The job in the run folder is finished: a resume would change nothing, so it does nothing."""


def default_run_dir() -> Path:
    return Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


def create_run_folder(run_dir: Path, config: CellConfig) -> None:
    """Make the run folder whole or not at all: its identity and its journal are written in a staging
    folder beside it, which is then renamed into place."""
    if run_dir.is_file():
        raise RunFolderError(f"{run_dir} is a file, not a run folder; pick another --run-dir")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise RunFolderError(f"{run_dir} already holds a run; pick another --run-dir or use --resume {run_dir}")
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{run_dir.name}.", dir=run_dir.parent))
    try:
        job_id = str(uuid.uuid4())
        write_json_atomically(staging / RUN_FILE, {"job_id": job_id, "created_utc": datetime.now(UTC).isoformat(),
                                                   "config": config.model_dump(mode="json")})
        Journal(staging, create=True, job_id=job_id).close()
        if run_dir.exists():
            run_dir.rmdir()
        os.replace(staging, run_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def read_run_file(run_dir: Path) -> dict[str, Any]:
    """Raises RunFolderError: the folder has no readable run file."""
    path = run_dir / RUN_FILE
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("job_id"), str) or "config" not in data:
            raise ValueError("it lacks the job id or the configuration")
        return data
    except FileNotFoundError:
        raise RunFolderError(f"{run_dir}: no {RUN_FILE}; is this a run folder?") from None
    except ValueError as exc:
        raise RunFolderError(f"{path} is damaged ({exc}); the job can't be resumed from it") from None


def job_id_of(run_dir: Path) -> str:
    return str(read_run_file(run_dir)["job_id"])


def set_journal_aside(run_dir: Path) -> Path:
    """Move a run folder's journal (and its head) aside and put a fresh, empty one for the same job in its
    place; returns where the old one now is. Nothing is deleted: the old journal stays for the post-mortem.

    Raises:
        RunFolderError: not a run folder, or its run file is damaged.
    """
    run_dir = Path(run_dir)
    job_id = job_id_of(run_dir)
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    kept = run_dir / f"untrusted-{stamp}"
    kept.mkdir()
    for path in run_dir.iterdir():
        if path.name.startswith(JOURNAL_FILE) or path.name == HEAD_FILE:
            os.replace(path, kept / path.name)
    with Journal(run_dir, create=True, job_id=job_id) as fresh:
        fresh.set_meta(LOOK_BEFORE_TYING, True)
    return kept


def job_finished(journal: Journal) -> bool:
    """Every placement done, no tie planned or unconfirmed, and no failed tie the runner would offer again."""
    placements = journal.placements()
    if not placements or any(state != "done" for state, _, _ in placements.values()):
        return False
    return not any(c.state in (TieState.PLANNED, TieState.STARTED)
                   or (c.state is TieState.FAILED and c.attempts < MAX_TIE_ATTEMPTS) for c in journal.crossings())
