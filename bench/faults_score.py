"""The fault campaign's scoring of one run (``bench.faults``): from the simulator's wire state (the bench may
read it; the product never does) and the job's own journal and fault log."""

from __future__ import annotations

import json
import shutil
import sqlite3
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mocks.faults import read_fault_log


def job_state(run_dir: Path) -> str:
    summary = run_dir / "summary.json"
    try:
        return str(json.loads(summary.read_text()).get("state", "?"))
    except (OSError, ValueError):
        return "?"


def fired(run_dir: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    for entry in read_fault_log(run_dir):
        out[entry["kind"]] = out.get(entry["kind"], 0) + 1
    return out


def score(run_dir: Path, refused: bool) -> tuple[int, int, int]:
    """(double ties, lost ties, of those the ones never detected) from the sim's wire state and the journal's
    reports. A job whose resume was refused told the operator why, for every crossing it had not tied: none of
    them is lost."""
    from mocks.cell_plugin import SimWorldSettings
    from mocks.sim_cell import make_rig
    from mocks.sim_world import SimWorld

    run = json.loads((run_dir / "run.json").read_text())
    settings = SimWorldSettings.model_validate(run["config"]["sim"])
    state = run_dir / "sim_world.json"
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "w.json"
        shutil.copy2(state, copy)
        world = SimWorld(make_rig(settings.options()), copy, settings.options().nose)
    wires = world.score()
    if refused:
        return wires.double_ties, 0, 0
    reported, known = _reported_positions(run_dir), _journal_positions(run_dir)
    untied = [c for c in world.nose.reachable(world.mat) if c.index not in world.tied_crossings()]
    tree = cKDTree(reported) if len(reported) else None
    known_tree = cKDTree(known) if len(known) else None
    lost = unseen = 0
    for crossing in untied:
        point = (world.mat.T_base_mat @ np.array([*crossing.tie_point_mm, 1.0]))[:3]
        if tree is None or tree.query(point)[0] > 25.0:
            lost += 1
            unseen += known_tree is None or known_tree.query(point)[0] > 25.0
    return wires.double_ties, lost, unseen


def _reported_positions(run_dir: Path) -> np.ndarray:
    """Crossings the journal reports as not tied, with a reason (skipped or failed)."""
    return _journal_query(run_dir, "SELECT x_mm, y_mm, z_mm FROM crossings WHERE state IN ('skipped', 'failed') "
                                   "AND note != ''")


def _journal_positions(run_dir: Path) -> np.ndarray:
    """Every crossing the journal holds, whatever its state."""
    return _journal_query(run_dir, "SELECT x_mm, y_mm, z_mm FROM crossings")


def _journal_query(run_dir: Path, sql: str) -> np.ndarray:
    try:
        db = sqlite3.connect(f"file:{run_dir / 'journal.sqlite'}?mode=ro", uri=True)
        rows = db.execute(sql).fetchall()
        db.close()
    except sqlite3.DatabaseError:
        return np.zeros((0, 3))
    return np.array(rows, dtype=float).reshape(-1, 3)
