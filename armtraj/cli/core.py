"""Core subcommands: solve, verify, plot, reproduce-paper."""

from __future__ import annotations

import argparse
import math

from armtraj.check.feasible import is_feasible, verified
from armtraj.check.verifier import verify
from armtraj.cli.common import EXIT_INFEASIBLE, EXIT_OK, print_json
from armtraj.errors import InputError
from armtraj.ocp.exact import solve
from armtraj.paper import reproduce_paper
from armtraj.plotting import plot_trajectory
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


def register(sub: argparse._SubParsersAction) -> None:
    """Add solve, verify, plot and reproduce-paper."""
    p = sub.add_parser("solve", help="solve a problem file with the exact OCP")
    p.add_argument("problem", help="armtraj.problem/1 JSON file")
    p.add_argument("-o", "--out", required=True, help="trajectory JSON to write")
    p.add_argument("--starts", type=int, default=1, help="multi-start count (default 1)")
    p.add_argument(
        "--time-budget",
        type=float,
        metavar="SEC",
        help="wall-clock budget (s): past it no new start begins and the running one stops",
    )
    p.add_argument("--plot", help="also write a figure (PNG)")
    p.set_defaults(handler=_solve)

    p = sub.add_parser("verify", help="check a trajectory in continuous time; prints JSON")
    p.add_argument("problem")
    p.add_argument("trajectory")
    p.set_defaults(handler=_verify)

    p = sub.add_parser("plot", help="draw a trajectory like the paper's Fig. 4")
    p.add_argument("problem")
    p.add_argument("trajectory")
    p.add_argument("-o", "--out", required=True, help="PNG to write")
    p.set_defaults(handler=_plot)

    p = sub.add_parser("reproduce-paper", help="solve the paper's four cases (Table 2)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--starts", type=int, default=4, help="multi-start count (default 4)")
    p.set_defaults(handler=_reproduce)


def _solve(args: argparse.Namespace) -> int:
    if args.starts < 1:
        raise InputError(f"--starts: must be at least 1, got {args.starts}")
    budget = args.time_budget
    if budget is not None and not (budget > 0 and math.isfinite(budget)):
        raise InputError(f"--time-budget: must be a positive number of seconds, got {budget}")
    problem = Problem.load(args.problem)
    traj, report = verified(problem, solve(problem, starts=args.starts, time_budget_s=budget))
    traj.save(args.out)
    if args.plot:
        plot_trajectory(problem, traj, args.plot)
    print_json(
        {
            "status": traj.status,
            "t_f": traj.t_f if len(traj.t) else None,
            "feasible": is_feasible(report, traj),
            "solve_time_s": round(traj.solve_time_s, 4),
            "iterations": traj.iterations,
            "message": traj.message,
        }
    )
    return EXIT_OK if is_feasible(report, traj) else EXIT_INFEASIBLE


def _verify(args: argparse.Namespace) -> int:
    report = verify(Problem.load(args.problem), Trajectory.load(args.trajectory))
    print_json(report.to_dict(), indent=2)
    return EXIT_OK if report.feasible else EXIT_INFEASIBLE


def _plot(args: argparse.Namespace) -> int:
    plot_trajectory(Problem.load(args.problem), Trajectory.load(args.trajectory), args.out)
    return EXIT_OK


def _reproduce(args: argparse.Namespace) -> int:
    rows = reproduce_paper(args.out, starts=args.starts)
    for row in rows:
        print_json(row)
    return EXIT_OK if all(r["feasible"] for r in rows) else EXIT_INFEASIBLE
