"""Run an evaluation: tasks, one worker process per method, resumption, gaps, report.

The output folder is the evaluation. Running the same command again (or with more tasks or
more methods) only runs the pairs that are not in ``results.jsonl`` yet; a task id whose
stored problem differs from the new one is refused rather than silently mixed.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.errors import InputError
from armtraj.eval.methods import MethodOptions, MethodSpec, check_available
from armtraj.eval.metrics import method_order
from armtraj.eval.provenance import provenance
from armtraj.eval.report import write_report
from armtraj.eval.results import (
    EVAL_FILE,
    append_rows,
    make_row,
    pair_key,
    problem_path,
    read_rows,
    rewrite_rows,
    trajectory_path,
    with_gaps,
)
from armtraj.eval.worker import EXIT_SETUP, marker_path
from armtraj.io import dumps, jsonable, read_json, write_json
from armtraj.paper import PAPER_CASES, case_path
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


@dataclass(frozen=True)
class EvalConfig:
    """One `armtraj eval` invocation."""

    out: Path  #: output folder (created; an existing one is resumed)
    methods: tuple[MethodSpec, ...]  #: methods to run, in report order
    options: MethodOptions = field(default_factory=MethodOptions)  #: given to every method
    problems_dir: Path | None = None  #: tasks from *.json files here (id = file stem) ...
    distribution: str | None = None  #: ... or from this distribution (name or file)
    n: int = 0  #: number of distribution tasks
    seed: int = 0  #: distribution seed
    paper_cases: bool = True  #: also run the paper's cases 1-4 (reported apart, as Table 2)
    command: str = ""  #: the command line, for provenance

    def __post_init__(self) -> None:
        if (self.problems_dir is None) == (self.distribution is None):
            raise ValueError("give exactly one of problems_dir or distribution")
        if self.distribution is not None and self.n < 1:
            raise ValueError(f"n: must be at least 1, got {self.n}")
        if self.seed < 0:
            raise ValueError(f"seed: must not be negative, got {self.seed}")
        if not self.methods:
            raise ValueError("methods: at least one")

    def to_dict(self) -> dict:
        """The config as JSON values, as eval.json records every invocation's."""
        return {
            "out": str(self.out),
            "methods": [m.to_dict() for m in self.methods],
            "options": self.options.to_dict(),
            "problems_dir": None if self.problems_dir is None else str(self.problems_dir),
            "distribution": self.distribution,
            "n": self.n if self.distribution is not None else None,
            "seed": self.seed if self.distribution is not None else None,
            "paper_cases": self.paper_cases,
            "command": self.command,
        }


@dataclass(frozen=True)
class Task:
    """One task of the evaluation: its id, its report group and its problem."""

    task: str  #: id: file stem, ``<distribution>-s<seed>-<index>`` or ``paper-case<k>``
    group: str  #: "main" (summarised) or "paper" (Table 2)
    problem: Problem


def paper_tasks() -> list[Task]:
    """The paper's cases (Table 2) whose scenario files exist, as tasks of group ``paper``
    (missing ones are noted in the report)."""
    tasks = []
    for k in sorted(PAPER_CASES):
        path = case_path(k)
        if path.exists():
            tasks.append(Task(f"paper-case{k}", "paper", _load(path)))
    return tasks


def _load(path: Path) -> Problem:
    try:
        return Problem.load(path)
    except InputError as err:
        msg = str(err)
        raise InputError(msg if str(path) in msg else f"{path}: {msg}") from None


def build_tasks(config: EvalConfig) -> list[Task]:
    """The tasks of ``config``: its problem files or distribution draws, then the paper's cases."""
    if config.problems_dir is not None:
        folder = Path(config.problems_dir)
        if not folder.is_dir():
            raise InputError(f"--problems: {folder} is not a folder")
        files = sorted(folder.glob("*.json"))
        if not files:
            raise InputError(f"--problems: no *.json problem files in {folder}")
        tasks = [Task(p.stem, "main", _load(p)) for p in files]
    else:
        dist = get_distribution(config.distribution)
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", dist.name)
        tasks = [
            Task(f"{slug}-s{config.seed}-{i:05d}", "main", dist.sample(config.seed, i))
            for i in range(config.n)
        ]
    if config.paper_cases:
        tasks += paper_tasks()
    return tasks


def store_problems(out: Path, tasks: list[Task]) -> None:
    """Write each task's problem; refuse a task id that already holds a different problem."""
    for t in tasks:
        path = problem_path(out, t.task)
        data = t.problem.to_dict()
        if path.exists():
            if read_json(path, "problem") != jsonable(data):
                raise InputError(
                    f"{path}: task {t.task} already holds a different problem; "
                    "use a fresh --out folder for a different task set"
                )
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        t.problem.save(path)


def _record_invocation(out: Path, config: EvalConfig) -> dict:
    path = out / EVAL_FILE
    empty = {"methods": [], "invocations": []}
    state = read_json(path, "evaluation state") if path.exists() else empty
    for m in config.methods:
        if m.name not in state["methods"]:
            state["methods"].append(m.name)
    state["invocations"].append({"config": config.to_dict(), **provenance(config.command)})
    write_json(path, state)
    return state


def _run_method(out: Path, spec: MethodSpec, options: MethodOptions, tasks: list[Task]) -> str:
    """Run one method on its pending tasks; returns "" or why the method could not run."""
    while True:
        done = {r["key"] for r in read_rows(out)}
        pending = [t for t in tasks if pair_key(spec.name, t.task) not in done]
        if not pending:
            return ""
        print(
            f"armtraj eval: {spec.name}: {len(pending)} of {len(tasks)} tasks to run",
            file=sys.stderr,
        )
        job = {
            "out": str(out),
            "method": spec.to_dict(),
            "options": options.to_dict(),
            "tasks": [{"task": t.task, "group": t.group} for t in pending],
        }
        marker = marker_path(out, spec.name)
        marker.unlink(missing_ok=True)
        with tempfile.NamedTemporaryFile("w", suffix=".json", dir=out, delete=False) as f:
            f.write(dumps(job))
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "armtraj.eval.worker", f.name], check=False
            )
        finally:
            os.unlink(f.name)
        if proc.returncode == 0:
            return ""
        if proc.returncode == EXIT_SETUP:
            return "setup failed (see runs.jsonl)"
        # The process died: the marker names the pair that killed it; record it and go on.
        task, _, phase = (marker.read_text() if marker.exists() else "").partition("\n")
        victim = next((t for t in pending if t.task == task), None)
        if victim is None:
            return f"worker exited with code {proc.returncode} outside any task"
        if pair_key(spec.name, task) not in {r["key"] for r in read_rows(out)}:
            _record_death(out, spec, victim, proc.returncode, phase.strip() or "call")


def _record_death(out: Path, spec: MethodSpec, task: Task, code: int, phase: str) -> None:
    how = f"signal {-code}" if code < 0 else f"exit code {code}"
    error = f"worker process died ({how}) in its {phase}"
    traj = Trajectory.failure(task.problem.arm.n, "failed", spec.name, f"crash: {error}")
    path = trajectory_path(out, spec.name, task.task)
    traj.save(path)
    report = verify(task.problem, Trajectory.load(path))
    row = make_row(
        task=task.task,
        method=spec.name,
        group=task.group,
        status="failed",
        feasible=is_feasible(report, traj),
        t_f=None,
        wall_time_s=None,
        iterations=0,
        n_circles=len(task.problem.circles),
        traj_method=spec.name,
        verify_reason=report.reason,
        message=traj.message,
        error=error,
    )  # wall time unknown: the call never returned
    append_rows(out, [row])


def finalize(out: Path, preferred: list[str]) -> list[dict]:
    """Recompute every gap over all pairs and rewrite results.jsonl in a stable order."""
    rows = with_gaps(read_rows(out))
    order = {m: i for i, m in enumerate(method_order(rows, preferred))}
    rows.sort(key=lambda r: (r.get("group") != "main", order[r["method"]], r["task"]))
    rewrite_rows(out, rows)
    return rows


def run_eval(config: EvalConfig) -> dict:
    """Run (or resume) the evaluation, then write the report. Returns the outcome."""
    out = Path(config.out)
    for spec in config.methods:
        check_available(spec, config.options)
    tasks = build_tasks(config)
    out.mkdir(parents=True, exist_ok=True)
    store_problems(out, tasks)
    state = _record_invocation(out, config)
    not_run = {}
    for spec in config.methods:
        why = _run_method(out, spec, config.options, tasks)
        if why:
            not_run[spec.name] = why
    rows = finalize(out, state["methods"])
    summary = write_report(out)
    return {"rows": rows, "summary": summary, "not_run": not_run}
