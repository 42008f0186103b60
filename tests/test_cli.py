"""The command line's conventions: results on stdout, one-line errors on stderr, help for everything,
``--version``, progress that suits a terminal and a log, and questions that the live bar leaves alone."""

from __future__ import annotations

import argparse
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from cell import operator as operator_module
from cell.cli import build_parser, package_version
from cell.operator import ConsoleOperator
from cell.progress import RunProgress
from tests.cli_in_process import cli_in_process


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """A real ``python -m cell.cli`` process: for the entry point itself (``--version``, argparse's exit); the
    other conventions are checked on ``cell.cli.main`` in this process, the same streams without the start-up."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-m", "cell.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=cwd, env=env)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_version_answers_on_stdout() -> None:
    result = _cli("--version")
    assert result.returncode == 0 and result.stderr == ""
    assert result.stdout.strip() == f"rebar-cell {package_version()}" and package_version() != "unknown"


def test_help_and_version_import_no_command() -> None:
    """`--help` and `--version` answer without importing any command's module (the simulator, OpenCV, rerun:
    seconds of start-up); a command line imports only the command it names."""
    probe = ("import contextlib, sys\n"
             "from cell.cli import COMMANDS, main\n"
             "for argv in (['--version'], ['--help'], ['report', '--help']):\n"
             "    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(None):\n"
             "        main(argv)\n"
             "    print(' '.join(sorted({c.module for c in COMMANDS.values()} & set(sys.modules))) or '-')\n")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60,
                            cwd=Path(__file__).parents[1])
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:3] == ["-", "-", "cell.report_command"]


def test_every_subcommand_has_a_description_and_every_argument_a_help_text() -> None:
    commands = _subparsers(build_parser())
    assert {"run", "report", "detect", "record", "replay", "calibrate", "validate"} <= set(commands)
    for name, parser in commands.items():
        assert parser.description, f"{name} has no description"
        for action in parser._actions:
            if not isinstance(action, argparse._HelpAction):
                assert action.help, f"{name} {action.option_strings or action.dest} has no help text"


def test_a_bad_config_path_is_one_line_on_stderr_alone(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    result = cli_in_process(capfd, "run", "--config", str(tmp_path / "missing.toml"), "--run-dir",
                            str(tmp_path / "run"))
    assert result.returncode == 2 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "missing.toml" in result.stderr
    assert not (tmp_path / "run").exists()


def test_a_usage_error_is_one_line_on_stderr() -> None:
    result = _cli("run", "--no-such-flag")
    assert result.returncode == 2 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1
    assert "unrecognized arguments: --no-such-flag" in result.stderr and "--help" in result.stderr


def test_an_existing_rrd_is_never_overwritten(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    rrd = tmp_path / "keep.rrd"
    rrd.write_bytes(b"a recording someone needs")
    result = cli_in_process(capfd, "run", "--run-dir", str(tmp_path / "run"), "--rrd", str(rrd))
    assert result.returncode == 2 and result.stdout == ""
    assert "never overwritten" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert rrd.read_bytes() == b"a recording someone needs" and not (tmp_path / "run").exists()


def test_replay_errors_go_to_stderr(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    result = cli_in_process(capfd, "replay", str(tmp_path / "nothing"))
    assert result.returncode == 2 and result.stdout == "" and "error" in result.stderr


def _plain() -> tuple[RunProgress, io.StringIO]:
    out = io.StringIO()
    return RunProgress(Console(file=out, width=200), placements=3), out


def test_progress_off_a_terminal_is_plain_lines_with_a_job_wide_count() -> None:
    progress, out = _plain()
    with progress:
        progress.placement_started(0, 0)
        progress.ties_planned(4)
        for i in range(4):
            progress.tie_done(f"tied crossing {i}")
        progress.placement_done()
        progress.placement_started(1, 1)
        progress.ties_planned(2)
        progress.tie_done("tied crossing 4")
    lines = out.getvalue().splitlines()
    assert lines[0] == "placement 0 (1 of 3)"
    assert lines[1].startswith("ties 1/≈12 ") and lines[1].endswith(": tied crossing 0")  # 4 + 2 placements x 4
    assert re.search(r"ties 5/≈9 ETA \d+:\d\d: tied crossing 4", lines[-1])  # 4 + 2 + the last placement at 3
    assert "\x1b[" not in out.getvalue()  # no terminal codes in a log


def test_progress_count_is_exact_once_every_placement_is_surveyed_and_continues_a_resumed_job() -> None:
    out = io.StringIO()
    progress = RunProgress(Console(file=out, width=200), placements=2, ties_before=7)
    with progress:
        progress.placement_started(1, 1)
        progress.ties_planned(3)
        progress.tie_done("tied crossing 9")
    assert "ties 8/10 " in out.getvalue()


def test_the_live_bar_stops_while_the_operator_is_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    progress = RunProgress(Console(file=io.StringIO(), force_terminal=True), placements=1, live=True)
    asked_while_live: list[bool] = []

    def ask(*args: object, **kwargs: object) -> bool:
        asked_while_live.append(progress._progress.live.is_started)
        return True

    monkeypatch.setattr(operator_module.Confirm, "ask", ask)
    with progress:
        operator = ConsoleOperator(Console(file=io.StringIO()), progress.paused)
        assert operator.continue_after_pause() and operator.confirm_unlock("stopped")
        assert progress._progress.live.is_started  # drawn again after the answer
    assert asked_while_live == [False, False]
