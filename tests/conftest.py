"""Fixtures shared across the suite, and the order the files are handed to the xdist workers."""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.gun_helpers import Fires

IDEAL_WORLD = Path(__file__).with_name("ideal_world.toml")


@pytest.fixture
def fires() -> Fires:
    return Fires()


@contextlib.contextmanager
def _across_workers(tmp_path_factory: pytest.TempPathFactory, name: str) -> Iterator[None]:
    """Held by one xdist worker of this run at a time (no lock without xdist: there is only one)."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        yield
        return
    # Each worker's base temp is popen-gwN inside the run's own directory, which they all share.
    with (tmp_path_factory.getbasetemp().parent / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def ideal_world_calibrated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``tests/ideal_world.toml``, with what the calibration wizard makes of that world already in the
    sim-calibration cache (``cell.compose.sim_wizard_calibration``), so a job in it loads that file as it
    would on any but its first run. The wizard runs at most once per test session: with xdist the first
    worker here runs it under a lock, and another one waits and then reads the cached file, rather than
    both running the same wizard at once."""
    from cell.compose import load_config, sim_wizard_calibration

    with _across_workers(tmp_path_factory, "ideal-world-calibration"):
        sim_wizard_calibration(load_config(IDEAL_WORLD))
    return IDEAL_WORLD


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The files with slow tests (whole simulated jobs, calibration wizards) first, in their own order, then
    the rest: xdist (``--dist loadfile --no-loadscope-reorder``) hands out whole files in this order, so
    the long files start at once and the short ones fill in behind them, instead of a long file starting
    last while the other worker has nothing left to do."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: each file's tests keep their order
