"""A camera that serves recorded captures, for CI, demos and re-running the vision on a site's data.

depthai's own holistic record/replay needs a connected device, so the cell replays its own capture
folders (vision/capture.py format) instead.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Self

from drivers.errors import DeviceNotConnectedError, DeviceNotFoundError, DeviceTimeoutError
from vision.capture import CAMERA_FILE, Capture, read_capture


class ReplayExhaustedError(DeviceTimeoutError):
    """Every capture has been served and the replay does not loop: no more frames will come.

    A ``DeviceTimeoutError`` (so a runner treats it like a camera that stopped delivering), with a
    type of its own so a script can end cleanly on it.
    """


class ReplayCamera:
    """Serves capture folders in order. Implements ``CameraPort``.

    ``folder_or_folders`` is a folder of capture folders (served sorted by name; hidden folders, such
    as ``write_capture``'s half-written staging folders, are skipped), a single capture folder, or a
    sequence of capture folders (served in the given order). With ``loop`` the replay starts over
    after the last capture instead of raising ``ReplayExhaustedError``. Captures are read lazily, one
    per ``capture()``.
    """

    def __init__(self, folder_or_folders: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
                 *, loop: bool = False) -> None:
        self._source = folder_or_folders
        self._loop = loop
        self._folders: list[Path] = []
        self._next = 0
        self._serial = ""
        self._open = False

    @property
    def serial(self) -> str:
        """The serial recorded in the first capture (each capture also carries its own)."""
        return self._serial

    @property
    def folders(self) -> list[Path]:
        """The capture folders this replay serves, in order (after connecting)."""
        return list(self._folders)

    def __enter__(self) -> Self:
        """List the captures and read the first one's serial.

        Raises:
            DeviceNotFoundError: the folder does not exist or holds no capture folders.
            CaptureError: the first capture is malformed.
        """
        self._folders = _list_captures(self._source)
        self._serial = read_capture(self._folders[0]).serial
        self._next = 0
        self._open = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._open = False

    def capture(self) -> Capture:
        """The next recorded capture, as it was recorded (serial, timestamp, poses, truth).

        Raises:
            ReplayExhaustedError: all captures served and ``loop`` is off.
            DeviceNotConnectedError: not open.
            CaptureError: this capture folder is malformed (the next call moves on to the one after).
        """
        if not self._open:
            raise DeviceNotConnectedError("camera", "the replay camera is not open; use it as a context manager")
        if self._next >= len(self._folders):
            if not self._loop:
                raise ReplayExhaustedError(
                    "camera", f"no more captures: all {len(self._folders)} replayed from {self._describe()}")
            self._next = 0
        folder = self._folders[self._next]
        self._next += 1
        return read_capture(folder)

    @property
    def remaining(self) -> int:
        """Captures left before exhaustion (ignoring ``loop``)."""
        return len(self._folders) - self._next

    def _describe(self) -> str:
        if isinstance(self._source, str | os.PathLike):
            return str(self._source)
        return f"{len(self._folders)} listed folders"


def _is_capture(folder: Path) -> bool:
    return (folder / CAMERA_FILE).is_file()


def _list_captures(source: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    if isinstance(source, str | os.PathLike):
        root = Path(source)
        if not root.is_dir():
            raise DeviceNotFoundError("camera", f"replay source {root} is not a folder")
        if _is_capture(root):
            return [root]
        folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not folders:
            raise DeviceNotFoundError("camera", f"replay source {root} holds no capture folders")
        return folders
    folders = [Path(p) for p in source]
    if not folders:
        raise DeviceNotFoundError("camera", "replay source is an empty list of capture folders")
    missing = [str(p) for p in folders if not p.is_dir()]
    if missing:
        raise DeviceNotFoundError("camera", f"replay capture folder(s) missing: {', '.join(missing)}")
    return folders
