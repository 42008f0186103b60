"""Parts of a job run as forked children of a process that imported the cell once (a fork server).

``python -m cell.cli run`` spends seconds importing the cell (numpy, scipy, rerun, matplotlib, the
vision and motion packages) before it does anything; a fault campaign runs thousands of parts. Here the
campaign imports ``cell.cli``'s run command once (``preload``), and each part is an ``os.fork()`` child
that calls ``cell.cli.main`` with its stdout and stderr on files and ends with its exit code. To the
product a part is a process as before: a SIGKILL or SIGTERM the fault injector sends to itself ends that
child alone, with the signal in its exit status; its signal dispositions are the defaults a fresh
``python`` has; nothing of a part returns to the parent but its exit status and its two files.

What fork copies: the parent holds no sqlite connection, no rerun recording and no thread of its own
when it forks (``preload`` checks; BLAS and OpenCV run single-threaded, and only rerun's idle runtime is
allowed), so a child inherits only imported modules and their caches.
"""

from __future__ import annotations

import gc
import importlib
import json
import os
import select
import signal
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PART_TIMEOUT_S = 600.0
_SIGNALS_RESET = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGPIPE)


@dataclass(frozen=True)
class PartResult:
    """A part's command line (without ``rebar-cell``), exit status (negative: the signal that ended it)
    and what it wrote on stderr."""

    args: tuple[str, ...]
    returncode: int
    stderr: str


PRELOADED = ("cell.cli", "cell.run_command", "cell.job", "cell.job_setup", "cell.compose", "cell.report",
             "mocks.cell_plugin", "mocks.sim_cell", "mocks.sim_world", "vision", "rerun", "scipy.spatial")
"""What a part of a job imports (``cell.cli``'s parser imports every subcommand)."""
IDLE_NATIVE_THREADS = ("tokio-rt-worker", "jemalloc_bg_thd")
"""Threads ``import rerun`` starts: an idle async runtime (for its network sinks, which a part does not
use) and the allocator's purger. A part's recording stream and file sink start their own threads, in the
child."""


def preload(warm: Callable[[], None] | None = None) -> None:
    """Import what a part of a job imports, then ``warm`` the caches, so that forked parts start with
    them; and check that nothing of it started a thread (fork would copy a lock a thread holds, never the
    thread)."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    cv2.setNumThreads(1)  # no pool threads to fork (and two jobs at once on two cores use no more)
    for name in PRELOADED:
        importlib.import_module(name)
    importlib.import_module("cell.cli").build_parser()
    if warm is not None:
        warm()
    gc.collect()
    gc.freeze()  # the children's collections leave what the server holds alone (fewer of its pages copied)
    others = [name for name in _other_threads() if name not in IDLE_NATIVE_THREADS]
    if others:
        raise RuntimeError(f"the fork server runs threads {others} after its imports: forking it would copy a lock "
                           "one of them holds (set OPENBLAS_NUM_THREADS=1 before numpy is imported)")


def _other_threads() -> list[str]:
    """The names of this process's threads but the main one (Linux; elsewhere none are seen)."""
    tasks = Path("/proc/self/task")
    if not tasks.exists():
        return []
    return [(task / "comm").read_text().strip() for task in tasks.iterdir() if task.name != str(os.getpid())]


def run_part(args: list[str], out_dir: Path, timeout_s: float = PART_TIMEOUT_S) -> PartResult:
    """Run ``rebar-cell *args`` as a forked child; its stdout and stderr go to ``out_dir`` (part.out,
    part.err, replaced each part). A part still running after ``timeout_s`` is killed (exit -9)."""
    out_path, err_path = out_dir / "part.out", out_dir / "part.err"
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        _child(args, out_path, err_path)
    status = _wait(pid, timeout_s)
    stderr = err_path.read_text(errors="replace") if err_path.exists() else ""
    if status is None:
        return PartResult(tuple(args), -signal.SIGKILL, stderr + f"\ntimed out after {timeout_s:.0f} s\n")
    return PartResult(tuple(args), os.waitstatus_to_exitcode(status), stderr)


def _child(args: list[str], out_path: Path, err_path: Path) -> None:
    code = 1
    try:
        for sig in _SIGNALS_RESET:
            signal.signal(sig, signal.SIG_DFL if sig != signal.SIGINT else signal.default_int_handler)
        for fd, path in ((1, out_path), (2, err_path)):
            target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(target, fd)
            os.close(target)
        # Fresh streams on the two descriptors, as a new interpreter has (the parent's may be anything).
        sys.stdout = open(1, "w", encoding="utf-8", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", encoding="utf-8", errors="backslashreplace", buffering=1, closefd=False)  # noqa: SIM115
        warnings.simplefilter("ignore")  # as PYTHONWARNINGS=ignore did for the subprocess
        import cell.cli

        code = cell.cli.main(args)
    except SystemExit as exc:  # argparse's errors and --help, as the interpreter would end on them
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if exc.code is not None and not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)
    except BaseException:  # an uncaught exception: a traceback and exit 1, as the interpreter does
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _wait(pid: int, timeout_s: float) -> int | None:
    """The child's wait status; None if it ran past ``timeout_s`` (then it is killed and reaped)."""
    fd = os.pidfd_open(pid)
    try:
        ready, _, _ = select.select([fd], [], [], timeout_s)
    finally:
        os.close(fd)
    if not ready:
        os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    return status if ready else None


@dataclass(frozen=True)
class Forked:
    """What one forked task gave back: its index, its JSON result (None if it died without one, then
    ``error`` says how), and the CPU time it and its parts used (user + system, s)."""

    index: int
    result: Any
    error: str
    cpu_s: float


def map_forked(task: Callable[[int], Any], indices: Iterable[int], workers: int, scratch: Path) -> Iterator[Forked]:
    """Run ``task(index)`` for each index in a forked child, ``workers`` at a time, as they finish. The
    children are forked from this (single-threaded) process, so each starts with what ``preload``
    imported; a task's result goes back as JSON in ``scratch``."""
    pending, running = list(indices), dict[int, int]()
    while pending or running:
        while pending and len(running) < max(1, workers):
            index = pending.pop(0)
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                _task_child(task, index, scratch / f"task{index:05d}.json")
            running[pid] = index
        pid, status, usage = os.wait4(-1, 0)
        if pid not in running:
            continue
        index = running.pop(pid)
        yield _collect(index, status, usage.ru_utime + usage.ru_stime, scratch / f"task{index:05d}.json")


def _task_child(task: Callable[[int], Any], index: int, out: Path) -> None:
    code = 0
    try:
        result: Any = {"result": task(index)}
    except BaseException:  # the bench's own error: handed back, so that the campaign shows it and goes on
        import traceback

        result, code = {"error": traceback.format_exc()}, 1
    try:
        out.write_text(json.dumps(result))
    finally:
        os._exit(code)


def _collect(index: int, status: int, cpu_s: float, out: Path) -> Forked:
    try:
        data = json.loads(out.read_text())
        out.unlink()
    except (OSError, ValueError):
        data = {"error": f"the task ended with exit status {os.waitstatus_to_exitcode(status)} and no result"}
    return Forked(index, data.get("result"), data.get("error", ""), cpu_s)
