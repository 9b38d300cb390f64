"""Planner subcommands: `armtraj plan` and `armtraj demo`."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from armtraj.check.feasible import is_feasible, verified
from armtraj.cli.common import EXIT_INFEASIBLE, EXIT_OK, print_json
from armtraj.datagen.distributions import get_distribution
from armtraj.errors import InputError
from armtraj.io import write_json
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import Structure
from armtraj.paper import PAPER_CASES, load_case
from armtraj.planner.pipeline import Planner, PlannerConfig, load_planner
from armtraj.plotting import plot_trajectory
from armtraj.problem import Problem


def register(sub: argparse._SubParsersAction) -> None:
    """Add plan and demo."""
    p = sub.add_parser("plan", help="plan a problem file with the learned planner")
    p.add_argument("problem", help="armtraj.problem/1 JSON file")
    p.add_argument("-o", "--out", required=True, help="trajectory JSON to write")
    p.add_argument("--model", help="run or checkpoint folder (default: the shipped model)")
    p.add_argument("--mode", default="refine", choices=["raw", "project", "refine"])
    p.add_argument("--plot", help="also write a figure (PNG)")
    p.add_argument(
        "--time-budget",
        type=float,
        default=PlannerConfig().time_budget_s,
        help="seconds one plan may take, exact fallback included (default %(default)s)",
    )
    p.set_defaults(handler=_plan)

    p = sub.add_parser(
        "demo", help="plan the paper's cases and seeded hera-reach tasks with the shipped model"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", help="run or checkpoint folder (default: the shipped model)")
    p.add_argument("--tasks", type=int, default=4, help="seeded hera-reach tasks (default 4)")
    p.add_argument("--seed", type=int, default=2026, help="seed of the hera-reach tasks")
    p.set_defaults(handler=_demo)


def _planner(
    model: str | None, time_budget_s: float | None = PlannerConfig().time_budget_s
) -> Planner:
    if model is not None and not Path(model).exists():
        raise InputError(f"--model: {model} does not exist")
    if time_budget_s is not None and not time_budget_s > 0:
        raise InputError(f"--time-budget: must be positive, got {time_budget_s}")
    return load_planner(model, PlannerConfig(time_budget_s=time_budget_s))


def _plan(args: argparse.Namespace) -> int:
    problem = Problem.load(args.problem)
    planner = _planner(args.model, args.time_budget)
    try:
        planned = planner.plan(problem, mode=args.mode)
    except ValueError as err:  # a task the model cannot take (arm size, circle count)
        raise InputError(str(err)) from None
    traj, report = verified(problem, planned)
    traj.save(args.out)
    if args.plot:
        plot_trajectory(problem, traj, args.plot)
    record = traj.plan
    print_json(
        {
            "status": traj.status,
            "method": traj.method,
            "t_f": traj.t_f if len(traj.t) else None,
            "feasible": is_feasible(report, traj),
            "answered_by": record.answered_by if record else None,
            "fallback": record.fallback if record else None,
            "clearance_kept": record.clearance if record else None,  # where it gave way
            "stages_ms": {k: round(v * 1e3, 2) for k, v in record.stages.items()} if record else {},
        }
    )
    return EXIT_OK if is_feasible(report, traj) else EXIT_INFEASIBLE


def _demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    planner = _planner(args.model)
    dist = get_distribution("hera-reach")
    tasks = [(f"case{k}", load_case(k)) for k in sorted(PAPER_CASES)]
    tasks += [(f"reach{i}", dist.sample(args.seed, i)) for i in range(args.tasks)]
    # Warm-up, outside the timings: every solver is built once. The planner's refine drops
    # circles far from its path, so its structures follow the task, not the task's structure.
    for _, problem in tasks:
        planner.plan(problem)
    for problem in {Structure.of(p): p for _, p in tasks}.values():
        solve(problem)
    rows = []
    for name, problem in tasks:
        problem.save(out / f"{name}.problem.json")
        began = time.perf_counter()
        planned = planner.plan(problem)
        plan_s = time.perf_counter() - began
        planned, plan_report = verified(problem, planned)
        exact, exact_report = verified(problem, solve(problem, starts=4))
        planned_ok = is_feasible(plan_report, planned)
        exact_ok = is_feasible(exact_report, exact)
        planned.save(out / f"{name}.json")
        exact.save(out / f"{name}.exact.json")
        plot_trajectory(problem, planned, out / f"{name}.png", title=name)
        rows.append(
            {
                "task": name,
                "circles": len(problem.circles),
                "method": planned.method,
                "plan_t_f": planned.t_f if planned_ok else None,
                "plan_ms": round(plan_s * 1e3, 2),
                "plan_feasible": planned_ok,
                "exact_t_f": exact.t_f if exact_ok else None,
                "exact_ms": round(exact.solve_time_s * 1e3, 1),
                "exact_feasible": exact_ok,
            }
        )
        print_json(rows[-1])
    write_json(out / "demo.json", rows)
    lines = [
        "| task | circles | planner t_f (s) | planner (ms) | method "
        "| exact 4-start t_f (s) | exact (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        tf = f"{r['plan_t_f']:.4f}" if r["plan_t_f"] else "infeasible"
        ex = f"{r['exact_t_f']:.4f}" if r["exact_t_f"] else "none found"
        lines.append(
            f"| {r['task']} | {r['circles']} | {tf} | {r['plan_ms']} | {r['method']} "
            f"| {ex} | {r['exact_ms']} |"
        )
    (out / "demo.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return EXIT_OK
