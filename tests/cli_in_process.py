"""``rebar-cell ARGS`` run in the test's own process: ``cell.cli.main``, which ``python -m cell.cli`` exits with,
its exit code and what reached stdout and stderr (the streams and file descriptors 1 and 2, as a subprocess's
pipes get them), without a new interpreter importing the whole cell again (seconds each). Tests of the process
itself (the entry point, a usage error's exit, a run killed by a signal) still start one."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile

import pytest

from cell.cli import main


def cli_in_process(capfd: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    capfd.readouterr()  # what the test printed before is not the command's
    code = main(list(args))
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(["rebar-cell", *args], code, out, err)


def cli_captured(*args: str) -> subprocess.CompletedProcess[str]:
    """``cli_in_process`` where pytest's ``capfd`` can't be had (a module-scoped fixture): stdout and stderr,
    and file descriptors 1 and 2 under them, go to files of their own while the command runs."""
    with (tempfile.TemporaryFile("w+", encoding="utf-8") as out,
          tempfile.TemporaryFile("w+", encoding="utf-8") as err):
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = main(list(args))
        finally:
            out.flush()
            err.flush()
            for fd, copy in zip((1, 2), saved, strict=True):
                os.dup2(copy, fd)
                os.close(copy)
        out.seek(0)
        err.seek(0)
        return subprocess.CompletedProcess(["rebar-cell", *args], code, out.read(), err.read())
