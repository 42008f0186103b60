"""The job over the real MCU gun driver and pyserial, against the firmware simulator on a pty."""

from __future__ import annotations

from pathlib import Path

import pytest
from rich.console import Console

from cell.compose import parse_config
from cell.job import resume_job, start_job
from cell.journal import Journal
from cell.journal_records import TieState
from mocks.gun_firmware import McuFirmwareSim

pytestmark = pytest.mark.slow

CONFIG = {"gun": {"kind": "sim-mcu", "done_timeout_s": 0.4}, "sim": {"errors": "ideal", "mat_size_mm": [800.0, 600.0]}}
"""The ideal world (its wizard calibration made once per session: the fixture), on a mat of three stations: the
point is the gun's wire protocol, not the mat."""


def test_a_late_done_stops_the_job_and_resume_neither_loses_nor_doubles_the_tie(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, ideal_world_calibrated: Path) -> None:
    original = McuFirmwareSim._on_tie
    seen = {"ties": 0}

    def late_fifth_done(self: McuFirmwareSim, seq: int) -> None:
        if seq != self._last_seq:
            seen["ties"] += 1
            if seen["ties"] == 5:
                self.delay_next_done(1.5)
        original(self, seq)

    monkeypatch.setattr(McuFirmwareSim, "_on_tie", late_fifth_done)
    run_dir = tmp_path / "run"
    first = start_job(parse_config(CONFIG), run_dir, rrd_path=None, console=Console(quiet=True))
    assert first.summary.state == "aborted"
    assert first.fault is not None and "GunTieUnconfirmedError" in first.fault
    with Journal(run_dir, create=False) as journal:
        assert len(journal.crossings(state=TieState.STARTED)) == 1
        assert len(journal.crossings(state=TieState.TIED)) == 4

    monkeypatch.setattr(McuFirmwareSim, "_on_tie", original)
    second = resume_job(run_dir, rrd_path=None, console=Console(quiet=True))
    assert second.fault is None and second.summary.state == "done"
    s = second.summary
    assert (s.ties_missed, s.double_ties, s.ties_off_crossing) == (0, 0, 0)
    assert s.ties_done == s.crossings_true
    with Journal(run_dir, create=False) as journal:
        notes = [c.note for c in journal.crossings(state=TieState.TIED)]
    assert sum(n.startswith("unconfirmed tie:") and "found wire" in n for n in notes) == 1
