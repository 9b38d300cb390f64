"""One method's run over its pending tasks, in a process of its own.

Started by the runner as ``python -m armtraj.eval.worker JOB.json``. It builds the method
once (setup), warms it up on one task per problem shape (untimed, but recorded), then calls
it on every task, timing only the call that returns the trajectory. Each trajectory is
saved, read back and checked by the reference verifier; the row is appended to
results.jsonl at once. An exception in a call is that pair's result; the run goes on.

Before each call (warm-up included) the task id is written to a marker file, so that if the
process dies outright (a segfault in a native library), the runner knows which pair killed it.
"""

from __future__ import annotations

import sys
import time
import traceback
from pathlib import Path

from tqdm import tqdm

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.eval.methods import MethodOptions, MethodSpec
from armtraj.eval.results import RUNS, append_rows, make_row, problem_path, trajectory_path
from armtraj.io import read_json
from armtraj.ocp.structure import Structure
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

#: Exit code when the method could not be set up at all.
EXIT_SETUP = 3


def marker_path(out: Path, method: str) -> Path:
    """The file naming the task the method's worker is on (read if the worker dies)."""
    return out / ".running" / f"{method}.task"


def _error_text(err: BaseException) -> str:
    frame = traceback.extract_tb(err.__traceback__)[-1:] if err.__traceback__ else []
    where = f" at {Path(frame[0].filename).name}:{frame[0].lineno}" if frame else ""
    return f"{type(err).__name__}: {err}{where}"[:2000]


def run_job(job: dict) -> int:
    """Set up the job's method, warm it up, run it on every task; 0, or `EXIT_SETUP`."""
    out = Path(job["out"])
    spec = MethodSpec(**job["method"])
    options = MethodOptions(**job["options"])
    tasks: list[dict] = job["tasks"]
    problems = {t["task"]: Problem.load(problem_path(out, t["task"])) for t in tasks}
    run = {"method": spec.name, "target": spec.target, "tasks": len(tasks), "began": time.time()}

    began = time.perf_counter()
    try:
        runner = spec.factory()(options)
    except Exception as err:  # noqa: BLE001 - reported to the runner, which goes on
        run.update(setup_s=time.perf_counter() - began, setup_error=_error_text(err))
        append_rows(out, [run], RUNS)
        print(
            f"armtraj eval: method {spec.name}: setup failed: {run['setup_error']}", file=sys.stderr
        )
        return EXIT_SETUP
    run["setup_s"] = time.perf_counter() - began

    # Warm-up: one call per problem structure (what a method builds a solver for), so no timed
    # call pays for a build or a cache fill.
    warm: dict[Structure, str] = {}
    for t in tasks:
        warm.setdefault(Structure.of(problems[t["task"]]), t["task"])
    marker = marker_path(out, spec.name)
    marker.parent.mkdir(parents=True, exist_ok=True)
    began = time.perf_counter()
    warm_errors = []
    for task in warm.values():
        marker.write_text(f"{task}\nwarm-up")
        try:
            runner(problems[task])
        except Exception as err:  # noqa: BLE001 - the timed call will record it
            warm_errors.append(f"{task}: {_error_text(err)}")
    run.update(warmup_s=time.perf_counter() - began, warmup_tasks=list(warm.values()))
    if warm_errors:
        run["warmup_errors"] = warm_errors[:10]

    for t in tqdm(tasks, desc=spec.name, unit="task", disable=None, file=sys.stderr):
        task = t["task"]
        problem = problems[task]
        marker.write_text(f"{task}\ntimed call")
        error = None
        t0 = time.perf_counter()
        try:
            traj = runner(problem)
        except Exception as err:  # noqa: BLE001 - a crash is this pair's result
            traj = None
            error = _error_text(err)
        wall = time.perf_counter() - t0
        if traj is None or not isinstance(traj, Trajectory):
            if error is None:
                error = f"returned {type(traj).__name__}, not a Trajectory"
            traj = Trajectory.failure(problem.arm.n, "failed", spec.name, f"crash: {error}")
        path = trajectory_path(out, spec.name, task)
        traj.save(path)
        try:
            stored = Trajectory.load(path)  # verify exactly what a user would read back
            report = verify(problem, stored)
            reason = report.reason
        except Exception as err:  # noqa: BLE001 - a malformed trajectory is infeasible
            stored, report = traj, None
            reason = f"not verifiable: {_error_text(err)}"
        fallback = stored.extra.get("fallback")
        row = make_row(
            task=task,
            method=spec.name,
            group=t.get("group", "main"),
            status=stored.status,
            feasible=bool(report is not None and is_feasible(report, stored)),
            t_f=stored.t_f if len(stored.t) else None,
            wall_time_s=wall,
            iterations=int(stored.iterations),
            fallback=None if fallback is None else bool(fallback),
            n_circles=len(problem.circles),
            traj_method=stored.method,
            solve_time_s=stored.solve_time_s,
            verify_reason=reason,
            message=stored.message[:500],
            error=error,
            stages=stored.extra.get("stages"),
        )
        append_rows(out, [row])
    marker.unlink(missing_ok=True)
    run["ended"] = time.time()
    append_rows(out, [run], RUNS)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m armtraj.eval.worker JOB.json``."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m armtraj.eval.worker JOB.json", file=sys.stderr)
        return 2
    return run_job(read_json(argv[0], "eval job"))


if __name__ == "__main__":
    sys.exit(main())
