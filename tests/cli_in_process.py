"""``rebar-cell ARGS`` run in the test's own process: ``cell.cli.main``, which ``python -m cell.cli`` exits with,
its exit code and what reached stdout and stderr (file descriptors 1 and 2, as a subprocess's pipes get them),
without a new interpreter importing the whole cell again (seconds each). Tests of the process itself (the
entry point, a usage error's exit, a run killed by a signal) still start one."""

from __future__ import annotations

import subprocess

import pytest

from cell.cli import main


def cli_in_process(capfd: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    capfd.readouterr()  # what the test printed before is not the command's
    code = main(list(args))
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(["rebar-cell", *args], code, out, err)
