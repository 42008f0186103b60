"""Fault campaign: randomized small jobs under injected faults, each resumed until done or refused.

    python -m bench.faults --runs N --seed S --json OUT [--workers 2] [--keep DIR]

Each run draws a small simulated mat and a fault plan (one to three kinds at seeded rates per
opportunity, ``mocks.faults``), runs ``rebar-cell run`` in its own process (a SIGKILL must be able to
kill it), and resumes it (confirming protective-stop unlocks, as an operator at the cell would) until
it ends done, is refused, or runs out of parts. A journal-damage run has its journal damaged after the
first part; a refused resume is then followed by the survey the refusal offers. The figures, from the
simulator's wire state (the bench may read it; the product never does) and the job's own journal:

- ``double_ties``: crossings with more than one wire;
- ``lost_ties``: crossings the gun's nose could tie that carry no wire and that the job never reported
  (skipped or failed, with a reason; or the whole job refused with its reason);
- ``unfinished``: runs still not done after ``MAX_PARTS`` parts (the job says so; nothing of it is
  counted lost);
- ``never_detected``: of the lost ties, those the job's journal never held (no crossing within 25 mm): a
  miss of vision that the same world shows without faults, not a tie a fault made the job lose;
- ``tracebacks``: parts that printed a Python traceback instead of a one-line error;
- ``kinds``: how often each fault fired.
"""

from __future__ import annotations

import os

# One BLAS thread: two jobs run at once on two cores, and a fork server forks no idle BLAS thread pool.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import shutil
import sqlite3
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from bench.fork_parts import PART_TIMEOUT_S, Forked, PartResult, map_forked, preload, run_part
from bench.fork_warmup import calibrate, warm_caches
from mocks.faults import ALL_KINDS, JOURNAL_KINDS, PROCESS_KINDS, damage_journal, read_fault_log

MAX_PARTS = 20
MAT_SIZES_MM = ([650.0, 450.0], [700.0, 450.0])
"""Small jobs: two stations, 8-12 crossings (a 650 x 450 mm mat, 5-6 frames a part without faults), or
the same two stations over a wider strip of mat (more close looks). Larger mats cost a frame (~0.7 s of
CPU) per station and per look; 750 x 550 mm and beyond reach a corner where the wizard's depth model is
off by more than the touch-off's ±3 mm, and then stop without any fault."""
RATE_RANGE = {"default": (0.01, 0.08), "sigkill": (0.0005, 0.004), "sigterm": (0.0005, 0.004)}
"""Per-opportunity rates: a tie or a move is an opportunity for a gun or arm fault; any device call one
for a process signal (hundreds per part, hence the lower rates)."""


@dataclass
class RunOutcome:
    index: int
    kinds_planned: list[str]
    parts: int
    final: str
    double_ties: int
    lost_ties: int
    tracebacks: int
    never_detected: int = 0
    fired: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    cpu_s: float = 0.0
    notes: list[str] = field(default_factory=list)


def _plan(rng: np.random.Generator) -> tuple[dict[str, Any], list[str]]:
    kinds = [str(k) for k in rng.choice(ALL_KINDS, size=int(rng.integers(1, 4)), replace=False)]
    rates = {}
    for kind in kinds:
        if kind in JOURNAL_KINDS:
            continue
        lo, hi = RATE_RANGE.get(kind, RATE_RANGE["default"])
        rates[kind] = round(float(rng.uniform(lo, hi)), 4)
    return {"seed": int(rng.integers(1 << 30)), "rates": rates}, kinds


def _config(rng: np.random.Generator, plan: dict[str, Any]) -> str:
    size = MAT_SIZES_MM[0] if rng.random() < 0.75 else MAT_SIZES_MM[1]
    lines = ["[sim]", f"mat_seed = {int(rng.integers(1 << 20))}", f"render_seed = {int(rng.integers(1 << 20))}",
             f"clutter_count = {int(rng.integers(0, 2))}", f"mat_size_mm = [{size[0]}, {size[1]}]",
             "[sim.faults]", f"seed = {plan['seed']}", "[sim.faults.rates]"]
    lines += [f"{kind} = {rate}" for kind, rate in plan["rates"].items()]
    return "\n".join(lines) + "\n"


def _cli(folder: Path, *args: str) -> PartResult:
    return run_part(list(args), folder, PART_TIMEOUT_S)


def run_one(index: int, seed: int, work: Path) -> RunOutcome:
    """One randomized job, resumed until it ends; scored from the sim's wire state and the journal."""
    started = time.perf_counter()
    rng = np.random.default_rng([seed, index])
    plan, kinds = _plan(rng)
    folder = work / f"run{index:04d}"
    folder.mkdir(parents=True)
    config = folder / "cell.toml"
    config.write_text(_config(rng, plan))
    run_dir = folder / "job"
    outcome = RunOutcome(index, kinds, 0, "", 0, 0, 0)
    result = _cli(folder, "run", "--config", str(config), "--run-dir", str(run_dir))
    _log_part(folder, result)
    outcome.parts, refused = 1, False
    outcome.tracebacks += "Traceback" in result.stderr
    if "journal_damage" in kinds and result.returncode != 0 and (run_dir / "journal.sqlite").exists():
        how = ("truncate_wal", "garbage", "foreign")[int(rng.integers(3))]
        foreign = _foreign_journal(work, index) if how == "foreign" else None
        damage_journal(run_dir, how, rng, foreign)  # type: ignore[arg-type]
        outcome.notes.append(f"journal damaged: {how}")
    while result.returncode != 0 and outcome.parts < MAX_PARTS and run_dir.exists():
        if "can't be trusted" in result.stderr:
            refused = True
            result = _cli(folder, "run", "--resume", str(run_dir), "--survey", "--unlock-protective-stop")
        else:
            result = _cli(folder, "run", "--resume", str(run_dir), "--unlock-protective-stop")
        _log_part(folder, result)
        outcome.parts += 1
        outcome.tracebacks += "Traceback" in result.stderr
        if result.returncode == 2 and "can't be trusted" not in result.stderr and "--survey" not in result.args:
            outcome.notes.append(result.stderr.strip().splitlines()[-1] if result.stderr.strip() else "exit 2")
            break
    outcome.final = "done" if result.returncode == 0 else ("refused" if refused else f"exit {result.returncode}")
    if not run_dir.exists():
        outcome.final = "not started"
    else:
        # A job that ran out of parts says so (it is not done, and resumable): its untied crossings are
        # not lost silently. Counted apart, as unfinished.
        unfinished = outcome.final != "refused" and _job_state(run_dir) != "done"
        if unfinished:
            outcome.final = "unfinished"
        outcome.double_ties, outcome.lost_ties, outcome.never_detected = _score(
            run_dir, refused=outcome.final in ("refused", "unfinished"))
        outcome.fired = _fired(run_dir)
    outcome.seconds = time.perf_counter() - started
    return outcome


def _log_part(folder: Path, result: PartResult) -> None:
    """Each part's command, exit code and stderr, for the post-mortem of a run that went wrong."""
    with (folder / "parts.log").open("a") as log:
        log.write(f"$ rebar-cell {' '.join(result.args)}\nexit {result.returncode}\n{result.stderr}\n")


def _job_state(run_dir: Path) -> str:
    summary = run_dir / "summary.json"
    try:
        return str(json.loads(summary.read_text()).get("state", "?"))
    except (OSError, ValueError):
        return "?"


def _foreign_journal(work: Path, index: int) -> Path:
    """Another job's run folder, whose journal a person might copy in by mistake."""
    other = work / f"foreign{index:04d}"
    if not (other / "job" / "journal.sqlite").exists():
        _cli(other, "run", "--config", str(_small_config(other)), "--run-dir", str(other / "job"))
    return other / "job"


def _small_config(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "cell.toml"
    path.write_text("[sim]\nmat_size_mm = [800.0, 600.0]\nclutter_count = 0\n")
    return path


def _fired(run_dir: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    for entry in read_fault_log(run_dir):
        out[entry["kind"]] = out.get(entry["kind"], 0) + 1
    return out


def _score(run_dir: Path, refused: bool) -> tuple[int, int, int]:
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
    score = world.score()
    if refused:
        return score.double_ties, 0, 0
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
    return score.double_ties, lost, unseen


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


def _run_and_tidy(index: int, seed: int, work: Path, keep: bool) -> dict[str, Any]:
    """One run, in its forked child; its folder is removed once scored unless the campaign keeps them."""
    outcome = run_one(index, seed, work)
    if not keep:
        for folder in (work / f"run{index:04d}", work / f"foreign{index:04d}"):
            shutil.rmtree(folder, ignore_errors=True)
    return outcome.__dict__


def _outcome_of(done: Forked) -> RunOutcome:
    """A run's outcome as its forked child handed it back; a run the bench itself failed on is a problem."""
    if done.result is None:
        outcome = RunOutcome(done.index, [], 0, "bench error", 0, 0, 1, notes=[done.error])
    else:
        outcome = RunOutcome(**done.result)
    outcome.cpu_s = round(done.cpu_s, 2)
    return outcome


def _print_outcome(outcome: RunOutcome) -> None:
    flag = "" if not (outcome.double_ties or outcome.lost_ties or outcome.tracebacks) else "  <-- PROBLEM"
    print(f"run {outcome.index:4d}: {outcome.final:9s} parts {outcome.parts:2d} double {outcome.double_ties} "
          f"lost {outcome.lost_ties} (never detected {outcome.never_detected}) "
          f"tracebacks {outcome.tracebacks} faults {outcome.fired} "
          f"({outcome.seconds:.0f} s, cpu {outcome.cpu_s:.1f} s){flag}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="randomized jobs (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed")
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--workers", type=int, default=2, help="jobs run at once (default 2)")
    parser.add_argument("--keep", type=Path, help="keep every run folder under this folder")
    args = parser.parse_args(argv)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="rebar-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    for calibrated in map_forked(lambda _: calibrate(), [0], 1, work):  # the wizard, if the cache has no calibration
        if calibrated.error:
            raise SystemExit(f"the simulated world's calibration failed:\n{calibrated.error}")
    preload(warm_caches)
    outcomes: list[RunOutcome] = []
    for done in map_forked(lambda i: _run_and_tidy(i, args.seed, work, bool(args.keep)), range(args.runs),
                           args.workers, work):
        outcome = _outcome_of(done)
        outcomes.append(outcome)
        _print_outcome(outcome)
    outcomes.sort(key=lambda o: o.index)
    kinds: dict[str, int] = {kind: 0 for kind in ALL_KINDS}
    for outcome in outcomes:
        for kind, count in outcome.fired.items():
            kinds[kind] += count
        if any(note.startswith("journal damaged") for note in outcome.notes):
            kinds["journal_damage"] += 1
    figures = {
        "runs": len(outcomes), "seed": args.seed,
        "double_ties": sum(o.double_ties for o in outcomes), "lost_ties": sum(o.lost_ties for o in outcomes),
        "never_detected": sum(o.never_detected for o in outcomes),
        "tracebacks": sum(o.tracebacks for o in outcomes), "kinds": kinds,
        "finals": {f: sum(1 for o in outcomes if o.final == f) for f in sorted({o.final for o in outcomes})},
        "parts": sum(o.parts for o in outcomes), "seconds": round(time.perf_counter() - started, 1),
        "cpu_s_per_run": round(sum(o.cpu_s for o in outcomes) / max(1, len(outcomes)), 2),
        "problem_runs": [o.__dict__ for o in outcomes if o.double_ties or o.lost_ties or o.tracebacks],
        "process_kinds": list(PROCESS_KINDS),
    }
    print(json.dumps({k: v for k, v in figures.items() if k != "problem_runs"}, indent=1))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
