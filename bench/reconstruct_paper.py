"""Reconstruct the obstacle positions of the paper's four cases (Table 2), by search.

The paper gives each case's start, goal, minimum time t_f and solve time, but no obstacle
positions; its text says that case 1 shows one object, case 2's trajectory passes tangent to
its object, case 3 tangent to its object and to the robot top, and case 4 evades two objects.

The search (documented in docs/paper.md):

1. ``scan``: for one case, circles on a polar grid (centre distance and angle from the
   shoulder, radius) that the obstacle-free optimum touches but the start and goal poses
   clear by ``clearance + 0.005`` m, each solved with ``armtraj.exact.solve``. Results go to
   a JSON-lines file, one line per candidate, so a scan resumes where it stopped.
2. ``refine``: one candidate's centre slides along its ray from the shoulder, bisecting the
   distance until t_f meets the paper's value.
3. ``check``: solve the shipped scenario files with and without each circle (and without
   the body profile) and print t_f, which circles and whether the body profile are active,
   and the verifier's verdict.
4. ``cspace``: print the configuration space (q1 across, q2 down) of one case with given
   circles: ``1``, ``2``... where link 2 comes within the clearance of that circle, ``L``
   where link 1 does, ``B`` the body, ``*`` the obstacle-free optimum, ``o`` the optimum with
   the circles (``--solve``). It shows which way round a circle the optimum goes.

Usage::

    python bench/reconstruct_paper.py scan --case 3 --out bench/out/scan3.jsonl
    python bench/reconstruct_paper.py refine --case 3 --circle 0.2 2.4 0.03 --fixed ...
    python bench/reconstruct_paper.py check
    python bench/reconstruct_paper.py cspace --case 3 --circle -0.16456 0.21445 0.02 --solve
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armtraj.check.verifier import simulate, verify
from armtraj.geometry import body_gaps, circle_gaps, pose_clearance
from armtraj.io import append_jsonl, dumps, read_jsonl
from armtraj.ocp.exact import solve
from armtraj.paper import PAPER_CASES, load_case
from armtraj.problem import Problem

#: A circle or the body counts as active when the optimum comes this close (m) to the margin.
ACTIVE_TOL = 1e-3


@dataclass(frozen=True)
class Outcome:
    """One solve of a candidate scenario, summarised."""

    t_f: float  #: minimum time (s), nan if no feasible trajectory
    feasible: bool  #: the verifier's verdict
    circle_gaps: tuple[float, ...]  #: true min gap to each circle over the motion (m)
    body_gap: float  #: true min gap to the body profile over the motion (m)
    solve_time_s: float  #: wall time of the solve

    def active(self, clearance: float) -> list[bool]:
        """Per circle: whether the motion comes within the clearance (the circle binds)."""
        return [g < clearance + ACTIVE_TOL for g in self.circle_gaps]

    def body_active(self, clearance: float) -> bool:
        """Whether the motion comes within the clearance of the body (it binds)."""
        return self.body_gap < clearance + ACTIVE_TOL


def problem_with(case: int, circles: list[list[float]]) -> Problem:
    """The paper's case ``case`` (start, goal, HERA arm and body) with the given circles."""
    base = PAPER_CASES[case]
    return Problem.from_dict(
        {
            "schema": "armtraj.problem/1",
            "arm": "hera",
            "start": list(base.start),
            "goal": list(base.goal),
            "circles": circles,
            "body": "hera",
            "clearance": 0.005,
        }
    )


def evaluate(problem: Problem, starts: int) -> Outcome:
    """Solve, verify and measure the gaps to every obstacle along the verified motion."""
    traj = solve(problem, starts=starts)
    if traj.status != "ok":
        return Outcome(math.nan, False, (), math.nan, traj.solve_time_s)
    report = verify(problem, traj)
    _, states = simulate(problem, traj)
    q = states[:, : problem.arm.n]
    gaps = tuple(
        float(pose_clearance(problem.arm, q, np.asarray([c]), None).min()) for c in problem.circles
    )
    body = float(pose_clearance(problem.arm, q, np.zeros((0, 3)), problem.body).min())
    return Outcome(traj.t_f, report.feasible, gaps, body, traj.solve_time_s)


def _candidates(args: argparse.Namespace, fixed: list[list[float]]) -> list[list[float]]:
    """Polar grid of circles that cut into the obstacle-free optimum's sweep by at most
    ``--max-depth`` (deeper ones force long detours), clear of the start and goal poses."""
    base = problem_with(args.case, fixed)
    free = solve(base, starts=4)
    arm = base.arm
    out = []
    rhos = np.arange(*args.rho)
    angles = np.radians(np.arange(*args.angle))
    for rho, ang, r in itertools.product(rhos, angles, args.radii):
        c = [round(rho * math.cos(ang), 4), round(rho * math.sin(ang), 4), r]
        circ = np.asarray([c])
        ends = [pose_clearance(arm, np.asarray(p), circ, None) for p in (base.start, base.goal)]
        if min(ends) < base.clearance + args.end_margin:
            continue
        gaps = circle_gaps(arm, free.q, circ)[..., 0]  # (knots, links)
        # Link 1 cannot go around a circle in its sweep (the body closes the other way).
        if gaps[:, 0].min() < base.clearance:
            continue
        path_gap = float(gaps.min())
        if base.clearance - args.max_depth <= path_gap < base.clearance:
            out.append(c)
    return out


def cmd_scan(args: argparse.Namespace) -> None:
    """Solve every candidate circle not yet in ``--out`` (JSON lines, resumable)."""
    fixed = [list(c) for c in args.fixed]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if out.exists():
        done = {tuple(row["circle"]) for row in read_jsonl(out)}
    todo = [c for c in _candidates(args, fixed) if tuple(c) not in done]
    print(f"case {args.case}: {len(todo)} candidates to solve ({len(done)} done)", flush=True)
    for c in todo:
        problem = problem_with(args.case, [*fixed, c])
        res = evaluate(problem, args.starts)
        row = {
            "circle": c,
            "t_f": res.t_f,
            "feasible": res.feasible,
            "circle_gaps": res.circle_gaps,
            "body_gap": res.body_gap,
            "solve_time_s": round(res.solve_time_s, 3),
        }
        append_jsonl(out, row)
        print(dumps(row), flush=True)


def cmd_refine(args: argparse.Namespace) -> None:
    """Bisect the circle's distance from the shoulder so that t_f meets the target."""
    fixed = [list(c) for c in args.fixed]
    x, y, r = args.circle
    ang = math.atan2(y, x)
    target = args.target or PAPER_CASES[args.case].paper_t_f
    slow, fast = args.rho_range  # t_f(slow) > target > t_f(fast)
    for _ in range(args.steps):
        rho = 0.5 * (slow + fast)
        c = [round(rho * math.cos(ang), 5), round(rho * math.sin(ang), 5), r]
        res = evaluate(problem_with(args.case, [*fixed, c]), args.starts)
        print(
            dumps(
                {
                    "circle": c,
                    "t_f": res.t_f,
                    "feasible": res.feasible,
                    "circle_gaps": res.circle_gaps,
                    "body_gap": res.body_gap,
                }
            ),
            flush=True,
        )
        # A failed solve counts as too slow: the circle cuts too deep into the free sweep.
        if not res.t_f <= target:
            slow = rho
        else:
            fast = rho


def cmd_check(args: argparse.Namespace) -> None:
    """Each shipped case: t_f against the paper's, and which obstacles are active."""
    for case in sorted(PAPER_CASES):
        problem = load_case(case)
        res = evaluate(problem, args.starts)
        free = []
        for i in range(len(problem.circles)):
            rest = [list(c) for j, c in enumerate(problem.circles) if j != i]
            free.append(evaluate(problem_with(case, rest), args.starts).t_f)
        none = evaluate(problem_with(case, []), args.starts).t_f
        d = problem.to_dict()
        d["body"] = None
        no_body = evaluate(Problem.from_dict(d), args.starts).t_f
        paper = PAPER_CASES[case].paper_t_f
        print(
            dumps(
                {
                    "case": case,
                    "t_f": round(res.t_f, 5),
                    "paper_t_f": paper,
                    "rel_error": round(res.t_f / paper - 1, 4),
                    "t_f_without_circle_i": [round(v, 5) for v in free],
                    "t_f_no_circles": round(none, 5),
                    "t_f_no_body": round(no_body, 5),
                    "circles_active": res.active(problem.clearance),
                    "body_active": res.body_active(problem.clearance),
                    "circle_gaps": [round(g, 5) for g in res.circle_gaps],
                    "body_gap": round(res.body_gap, 5),
                    "feasible": res.feasible,
                }
            ),
            flush=True,
        )


def cmd_cspace(args: argparse.Namespace) -> None:
    """Print a character map of the joint space: free, blocked by circles or by the body."""
    problem = problem_with(args.case, [list(c) for c in args.circle])
    q1s = np.linspace(*args.q1, 71)
    q2s = np.linspace(args.q2[1], args.q2[0], 37)  # q2 decreasing down the rows
    grid_q = np.stack(np.meshgrid(q1s, q2s), -1)
    grid = np.full(grid_q.shape[:2], ".", dtype="<U1")
    margin = problem.clearance
    if problem.circles:
        gaps = circle_gaps(problem.arm, grid_q, np.asarray(problem.circles))
        for j in range(len(problem.circles)):
            grid[gaps[..., 1, j] < margin] = str(j + 1)[-1]
            grid[gaps[..., 0, j] < margin] = "L"
    grid[body_gaps(problem.arm, grid_q, problem.body).min(-1) < margin] = "B"

    def mark(q: np.ndarray, ch: str) -> None:
        for a, b in q:
            grid[np.argmin(abs(q2s - b)), np.argmin(abs(q1s - a))] = ch

    free = solve(problem_with(args.case, []), starts=args.starts)
    mark(free.q, "*")
    print(f"obstacle-free t_f {free.t_f:.5f}")
    if args.solve and problem.circles:
        traj = solve(problem, starts=args.starts)
        mark(traj.q, "o")
        gap = float(body_gaps(problem.arm, traj.q, problem.body).min())
        print(f"with circles t_f {traj.t_f:.5f}, closest body gap at the knots {gap:.4f} m")
    print(f"q1 {q1s[0]:.2f} .. {q1s[-1]:.2f} rad left to right; q2 (rad) per row")
    for i, row in enumerate(grid):
        print(f"{q2s[i]:6.2f} " + "".join(row))


def main() -> None:
    """The subcommands: scan, refine, check, cspace."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("scan")
    p.add_argument("--case", type=int, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--starts", type=int, default=4)
    p.add_argument(
        "--fixed",
        type=float,
        nargs=3,
        action="append",
        default=[],
        metavar=("X", "Y", "R"),
        help="circles kept in every candidate",
    )
    p.add_argument(
        "--rho",
        type=float,
        nargs=3,
        default=[0.10, 0.30, 0.01],
        metavar=("FROM", "TO", "STEP"),
        help="centre distances from the shoulder (m)",
    )
    p.add_argument(
        "--angle",
        type=float,
        nargs=3,
        default=[0.0, 180.0, 5.0],
        metavar=("FROM", "TO", "STEP"),
        help="centre angles from +x (degrees)",
    )
    p.add_argument("--radii", type=float, nargs="+", default=[0.015, 0.02, 0.03])
    p.add_argument(
        "--max-depth",
        type=float,
        default=0.015,
        help="how far (m) past the margin a candidate may cut into the free sweep",
    )
    p.add_argument(
        "--end-margin",
        type=float,
        default=0.005,
        help="extra gap (m) beyond the clearance from the start and goal poses",
    )
    p.set_defaults(fn=cmd_scan)
    p = sub.add_parser("refine")
    p.add_argument("--case", type=int, required=True)
    p.add_argument("--circle", type=float, nargs=3, required=True, metavar=("X", "Y", "R"))
    p.add_argument(
        "--fixed", type=float, nargs=3, action="append", default=[], metavar=("X", "Y", "R")
    )
    p.add_argument(
        "--rho-range",
        type=float,
        nargs=2,
        required=True,
        metavar=("SLOW", "FAST"),
        help="centre distances (m) where t_f is above and below the target",
    )
    p.add_argument("--target", type=float, default=None)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--starts", type=int, default=4)
    p.set_defaults(fn=cmd_refine)
    p = sub.add_parser("check")
    p.add_argument("--starts", type=int, default=4)
    p.set_defaults(fn=cmd_check)
    p = sub.add_parser("cspace")
    p.add_argument("--case", type=int, required=True)
    p.add_argument(
        "--circle", type=float, nargs=3, action="append", default=[], metavar=("X", "Y", "R")
    )
    p.add_argument("--q1", type=float, nargs=2, default=[1.0, 2.75], metavar=("LO", "HI"))
    p.add_argument("--q2", type=float, nargs=2, default=[-0.4, 1.4], metavar=("LO", "HI"))
    p.add_argument("--solve", action="store_true", help="also mark the optimum with the circles")
    p.add_argument("--starts", type=int, default=4)
    p.set_defaults(fn=cmd_cspace)
    args = parser.parse_args()
    began = time.perf_counter()
    args.fn(args)
    print(f"# {time.perf_counter() - began:.1f} s", flush=True)


if __name__ == "__main__":
    main()
