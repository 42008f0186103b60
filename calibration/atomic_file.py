"""Writing a file so that a crash, a kill or a full disk leaves either the old file or the new one.

Calibration files, the sim's wire state and job summaries are all written this way: a temporary file in
the same folder, flushed and fsynced, then renamed over the target, then the folder fsynced so the
rename itself survives a power cut.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_text_atomically(path: str | os.PathLike[str], text: str) -> Path:
    """Replace ``path`` with ``text`` (UTF-8) atomically; on any failure the old file is untouched."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass  # some file systems can't fsync a folder; the rename is still atomic
    return target


def write_json_atomically(path: str | os.PathLike[str], data: Any) -> Path:
    """``write_text_atomically`` of ``data`` as indented JSON."""
    return write_text_atomically(path, json.dumps(data, indent=1) + "\n")
