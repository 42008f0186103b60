"""The fault campaign's short sample (the long one: ``python -m bench.faults --runs 1000``): a few randomized
small jobs under faults, each resumed to its end, none of which may tie a crossing twice, lose one, or print
a traceback; and the fork server under it, whose parts are processes of their own.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bench.fork_parts import map_forked, run_part

pytestmark = pytest.mark.slow

SAMPLE_SEED = 18
"""Three runs whose plans are mostly faults that stop a part (camera timeouts, RTDE drops, stream stalls,
an unplugged gun) at rates near the top of their ranges: the sample's jobs are stopped and resumed."""


def test_a_short_campaign_ties_every_crossing_once_and_loses_none(tmp_path: Path) -> None:
    out, runs = tmp_path / "faults.json", tmp_path / "runs"
    result = subprocess.run([sys.executable, "-m", "bench.faults", "--runs", "3", "--seed", str(SAMPLE_SEED),
                             "--json", str(out), "--keep", str(runs)], capture_output=True, text=True, timeout=1200)
    assert result.returncode == 0, result.stderr[-3000:]
    figures = json.loads(out.read_text())
    assert figures["runs"] == 3
    assert (figures["double_ties"], figures["lost_ties"], figures["tracebacks"]) == (0, 0, 0), figures["problem_runs"]
    assert set(figures["finals"]) <= {"done", "refused", "unfinished"}, figures["finals"]
    assert sum(figures["kinds"].values()) > 0  # faults fired...
    assert figures["parts"] > figures["runs"]  # ...and stopped jobs, which were resumed
    for folder in sorted(runs.glob("run*")):
        log = (folder / "parts.log").read_text()
        assert log.startswith(f"$ rebar-cell run --config {folder / 'cell.toml'}")
        assert (folder / "job" / "summary.json").exists()


def test_a_forked_part_runs_the_cli_with_its_output_on_files(tmp_path: Path) -> None:
    ok = run_part(["--version"], tmp_path)
    assert ok.returncode == 0 and (tmp_path / "part.out").read_text().startswith("rebar-cell")
    bad = run_part(["run", "--no-such-flag"], tmp_path)
    assert bad.returncode == 2 and "error:" in bad.stderr and "Traceback" not in bad.stderr


def test_a_forked_task_killed_by_a_signal_or_failing_hands_back_how(tmp_path: Path) -> None:
    def task(index: int) -> int:
        if index == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        if index == 2:
            raise RuntimeError("the bench went wrong")
        return index * 10

    done = {d.index: d for d in map_forked(task, range(3), 2, tmp_path)}
    assert done[0].result == 0 and not done[0].error
    assert done[1].result is None and "exit status -9" in done[1].error
    assert done[2].result is None and "RuntimeError: the bench went wrong" in done[2].error
