"""What a job leaves for the post-mortem besides its journal: the recording (streamed live when asked),
the layout and, from a simulator only, the evaluation sidecar, and at the end of every part the report.

Kept out of ``cell.job`` so that the job only calls ``open_job_record`` when it starts and
``finish_job_record`` when it ends.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
from rich.console import Console

from calibration.calibration_file import CellCalibration
from cell.devices import CellDevices
from cell.job_plan import JobPlan
from cell.live_view import LiveView, ServeAddress
from cell.recording import RunRecorder, timeline_for
from cell.report import REPORT_FILE, render_report
from cell.run_sidecars import TieLog, write_evaluation, write_layout


def open_job_record(stack: contextlib.ExitStack, *, run_dir: Path, rrd_path: Path, job_id: str,
                    devices: CellDevices, calibration: CellCalibration, plan: JobPlan,
                    serve: ServeAddress | None, status: Console) -> RunRecorder:
    """The part's recorder, entered into ``stack`` (so it is closed, with its live view, when the job ends).

    Raises:
        RecordingExistsError: ``rrd_path`` exists.
    """
    site = devices.site
    stations = plan.stations_in_mat()
    bases = [p.T_mat_base for p in plan.placements]
    write_layout(run_dir, site.mat_outline_base_mm, stations, bases if len(bases) > 1 else ())
    live = LiveView(serve) if serve is not None else None
    centre = np.append(np.asarray(site.mat_outline_base_mm, dtype=float).mean(axis=0), site.mat_top_z_mm)
    recorder = stack.enter_context(RunRecorder(rrd_path, job_id, timeline_for(devices.clock), tie_log=TieLog(run_dir),
                                               live=live, look_at_mm=centre))
    if live is not None:
        status.print(f"live view: {live.url}" + (f"\n  {live.viewer_error}" if live.viewer_error else ""),
                     soft_wrap=True)
    recorder.calibration_frames(calibration)
    recorder.site(site.mat_outline_base_mm, site.mat_top_z_mm, stations)
    if devices.evaluation is not None:
        truth = devices.evaluation.true_tie_points()
        recorder.truth(truth)
        write_evaluation(run_dir, truth)
    return recorder


def finish_job_record(run_dir: Path) -> Path:
    """Render the run folder's report (after the part's summary is written); returns its path."""
    return render_report(run_dir, Path(run_dir) / REPORT_FILE)
