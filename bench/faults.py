"""Fault campaign: randomized small jobs under injected faults, each resumed until done or refused.

    python -m bench.faults --runs N --seed S --json OUT [--workers 2] [--keep DIR]

Each run draws a small simulated mat (two stations, ``MAT_SIZES_MM``) and a fault plan (one to three
kinds at seeded rates per opportunity, ``mocks.faults``), runs ``rebar-cell run`` as a process of its own
(a SIGKILL must be able to kill it), and resumes it (confirming protective-stop unlocks, as an operator
at the cell would) until it ends done, is refused, stops where only a person can go on, or runs out of
parts. A journal-damage run has its journal damaged after the first part; a refused resume is then
followed by the survey the refusal offers. The figures, from the simulator's wire state (the bench may
read it; the product never does) and the job's own journal (``bench.faults_score``):

- ``double_ties``: crossings with more than one wire;
- ``lost_ties``: crossings the gun's nose could tie that carry no wire and that the job never reported
  (skipped or failed, with a reason; or the whole job refused with its reason);
- ``unfinished``: runs still not done after ``MAX_PARTS`` parts (the job says so; nothing of it is
  counted lost);
- ``never_detected``: of the lost ties, those the job's journal never held (no crossing within 25 mm): a
  miss of vision that the same world shows without faults, not a tie a fault made the job lose;
- ``tracebacks``: parts that printed a Python traceback instead of a one-line error;
- ``kinds``: how often each fault fired; ``cpu_s_per_run``: user + system time of a run and its parts.

How parts run, and why: a thousand runs must fit in about an hour on two cores (some 7 s of CPU a run),
and a fresh ``python -m cell.cli`` spends about 3 s importing before it starts, a part's first frames
2 s more building the renderer's and the lens's tables. So the campaign is a fork server
(``bench.fork_parts``): it imports the cell once and fills those caches (``bench.fork_warmup``); each
run is a forked child of it, and each part of a run a forked child of that, calling ``cell.cli.main``
with its stdout and stderr on files. A part is still a process of its own to the product: the fault
injector's SIGKILL or SIGTERM ends that part alone, the signal shows in its exit status, and it shares
nothing with the next part but the run folder. Nothing is turned off: each part writes its recording,
report and captures as a job does (a run's folder is removed once it is scored, unless ``--keep``).
"""

from __future__ import annotations

import os

# One BLAS thread: two jobs run at once on two cores, and a fork server forks no idle BLAS thread pool.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.faults_score import fired, job_state, score
from bench.fork_parts import PART_TIMEOUT_S, Forked, PartResult, map_forked, preload, run_part
from bench.fork_warmup import calibrate, warm_caches
from mocks.faults import (
    ALL_KINDS,
    CAMERA_KINDS,
    GUN_KINDS,
    JOURNAL_KINDS,
    PROCESS_KINDS,
    damage_journal,
    read_fault_log,
)

MAX_PARTS = 20
NEEDS_A_PERSON = "resume from a terminal"
"""A stop only a person can clear (a tie to settle that neither a look nor the gun's count can): the run
ends there, as it would have after ``MAX_PARTS`` identical parts (refused or unfinished; nothing lost).
So does a run whose part stops where the part before it stopped, for the same reason, with no fault
fired in between (a touch-off finding the depth calibration drifted at a crossing, say): the world stops
it there, and every resume would."""
MAT_SIZES_MM = ([650.0, 450.0], [700.0, 450.0])
"""Small jobs: two stations, 8-12 crossings (a 650 x 450 mm mat, 5-6 frames a part without faults), or
the same two stations over a wider strip of mat (more close looks). Larger mats cost a frame (~0.7 s of
CPU) per station and per look; 750 x 550 mm and beyond reach a corner where the wizard's depth model is
off by more than the touch-off's ±3 mm, and then stop without any fault."""
RATE_RANGE = {"arm": (0.006, 0.05), "gun": (0.015, 0.08), "camera": (0.03, 0.15), "process": (0.0008, 0.004)}
"""Per-opportunity rates, by where the fault happens: a move is an opportunity for an arm fault (20-30 a
part), a tie for a gun fault (8-12 a job), a frame for a camera fault (5-9 a part), any device call for a
process signal (a hundred or more a part). About one fault fires a run, and most stop the part: each
resume costs 2.5-4 s of CPU (it looks back at the ties made before it), a part with no fault 5-6 s; so
these rates keep a run near 7 s and still fire each kind a hundred times or so in a thousand runs."""


def _rate_range(kind: str) -> tuple[float, float]:
    group = ("camera" if kind in CAMERA_KINDS else "gun" if kind in GUN_KINDS else
             "process" if kind in PROCESS_KINDS else "arm")
    return RATE_RANGE[group]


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
        lo, hi = _rate_range(kind)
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
        if job_state(run_dir) == "done":  # finished, short of a success: a resume finds nothing to do
            break
        if NEEDS_A_PERSON in result.stderr:  # every resume would stop there again, before tying anything
            outcome.notes.append(next(line for line in result.stderr.splitlines() if NEEDS_A_PERSON in line))
            break
        previous, fired_before = result, len(read_fault_log(run_dir))
        if "can't be trusted" in result.stderr:
            refused = True
            result = _cli(folder, "run", "--resume", str(run_dir), "--survey", "--unlock-protective-stop")
        else:
            result = _cli(folder, "run", "--resume", str(run_dir), "--unlock-protective-stop")
        _log_part(folder, result)
        outcome.parts += 1
        outcome.tracebacks += "Traceback" in result.stderr
        if _stuck(previous, result, faults_fired=len(read_fault_log(run_dir)) - fired_before):
            outcome.notes.append(f"the same stop twice running, no fault in between: {_stop_of(result)}")
            break  # the world, not a fault, stops it there: every resume would
        if result.returncode == 2 and "can't be trusted" not in result.stderr and "--survey" not in result.args:
            outcome.notes.append(_last_line(result))
            break
    outcome.final = "done" if result.returncode == 0 else ("refused" if refused else f"exit {result.returncode}")
    if not run_dir.exists():
        outcome.final = "not started"
    else:
        # A job that ran out of parts says so (it is not done, and resumable): its untied crossings are
        # not lost silently. Counted apart, as unfinished.
        unfinished = outcome.final != "refused" and job_state(run_dir) != "done"
        if unfinished:
            outcome.final = "unfinished"
        outcome.double_ties, outcome.lost_ties, outcome.never_detected = score(
            run_dir, refused=outcome.final in ("refused", "unfinished"))
        outcome.fired = fired(run_dir)
    outcome.seconds = time.perf_counter() - started
    return outcome


def _stuck(previous: PartResult, result: PartResult, faults_fired: int) -> bool:
    """Whether the part stopped where, and why, the one before it did, with no fault fired in between."""
    stop = _stop_of(result)
    return bool(stop) and stop == _stop_of(previous) and faults_fired == 0


def _stop_of(result: PartResult) -> str:
    """The line a part that stopped says why on ("" if none)."""
    return next((line for line in result.stderr.splitlines() if line.startswith("the job stopped:")), "")


def _last_line(result: PartResult) -> str:
    lines = result.stderr.strip().splitlines()
    return lines[-1] if lines else f"exit {result.returncode}"


def _log_part(folder: Path, result: PartResult) -> None:
    """Each part's command, exit code and stderr, for the post-mortem of a run that went wrong."""
    with (folder / "parts.log").open("a") as log:
        log.write(f"$ rebar-cell {' '.join(result.args)}\nexit {result.returncode}\n{result.stderr}\n")


def _foreign_journal(work: Path, index: int) -> Path:
    """Another job's run folder, whose journal a person might copy in by mistake."""
    other = work / f"foreign{index:04d}"
    if not (other / "job" / "journal.sqlite").exists():
        _cli(other, "run", "--config", str(_small_config(other)), "--run-dir", str(other / "job"))
    return other / "job"


def _small_config(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "cell.toml"
    width, length = MAT_SIZES_MM[0]
    path.write_text(f"[sim]\nmat_size_mm = [{width}, {length}]\nclutter_count = 0\n")
    return path


def _run_and_tidy(index: int, seed: int, work: Path, keep: bool) -> dict[str, Any]:
    """One run, in its forked child; its folder is removed once scored, unless the campaign keeps them or
    the run is a problem (its folder is then kept for the post-mortem)."""
    outcome = run_one(index, seed, work)
    if not keep and not _problem(outcome):
        for folder in (work / f"run{index:04d}", work / f"foreign{index:04d}"):
            shutil.rmtree(folder, ignore_errors=True)
    return outcome.__dict__


def _problem(outcome: RunOutcome) -> bool:
    return bool(outcome.double_ties or outcome.lost_ties or outcome.tracebacks)


def _outcome_of(done: Forked) -> RunOutcome:
    """A run's outcome as its forked child handed it back; a run the bench itself failed on is a problem."""
    if done.result is None:
        outcome = RunOutcome(done.index, [], 0, "bench error", 0, 0, 1, notes=[done.error])
    else:
        outcome = RunOutcome(**done.result)
    outcome.cpu_s = round(done.cpu_s, 2)
    return outcome


def _print_outcome(outcome: RunOutcome) -> None:
    flag = "  <-- PROBLEM" if _problem(outcome) else ""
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
        "problem_runs": [o.__dict__ for o in outcomes if _problem(o)],
        "process_kinds": list(PROCESS_KINDS),
    }
    print(json.dumps({k: v for k, v in figures.items() if k != "problem_runs"}, indent=1))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    if figures["problem_runs"]:
        print(f"the problem runs' folders are kept in {work}", flush=True)
    elif not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
