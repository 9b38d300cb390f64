"""More circles than the model saw: verified rate and gap of the planner with 4-8 circles.

The shipped network was trained on 0-3 circles; its masked Deep Sets pooling takes any number,
extrapolating, and the fast check, the infeasibility certificate and the exact fallback judge
the result. For each circle count k this script draws ``--n`` tasks like `hera-reach` (its
start and goal, and its circle rule with exactly k circles: centre at rho ~ U[0.08, 0.30] from
the shoulder, angle ~ U[0, pi], radius ~ U[0.015, 0.04], redrawn within clearance + 0.005 of
the start or goal pose; a draw that keeps fewer than k circles, or whose start or goal is in
collision, is replaced by the next index). Per task: the exact multi-start reference
(``solve(p, starts=4)``, verified) and the planner (``Planner(None)``, modes project and
refine, each call timed). Feasible is always `armtraj.check.feasible.is_feasible` on the
reference verifier's report. Prints one markdown table row per (k, mode).

    python bench/bench_circles.py --seed 13 --n 12 --kmin 4 --kmax 8
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.errors import InputError
from armtraj.ocp.exact import solve
from armtraj.planner.pipeline import Planner
from armtraj.problem import Problem

MODES = ("project", "refine")


def tasks_with(k: int, n: int, seed: int) -> list:
    """``n`` hera-reach tasks with exactly ``k`` circles, drawn by the distribution's own rule
    (index after index of ``seed``; a draw keeping fewer than k circles is skipped)."""
    dist = replace(get_distribution("hera-reach"), circle_count=(k, k))
    out, index = [], 0
    while len(out) < n:
        index += 1
        if index > 100 * n:
            raise RuntimeError(f"k={k}: only {len(out)} tasks in {index} draws")
        try:
            p = dist.sample(seed, index)
            p = Problem.from_dict(p.to_dict())  # start or goal in collision: ValueError
        except (ValueError, InputError):
            continue
        if len(p.circles) == k:
            out.append(p)
    return out


def pct(values: list[float], q: float) -> float:
    """Percentile ``q`` of ``values`` (nan if empty)."""
    return float(np.percentile(values, q)) if values else float("nan")


def main() -> None:
    """Run the benchmark and print the table (see the module)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=13, help="seed of the task draws")
    ap.add_argument("--n", type=int, default=12, help="tasks per circle count")
    ap.add_argument("--kmin", type=int, default=4, help="fewest circles")
    ap.add_argument("--kmax", type=int, default=8, help="most circles")
    ap.add_argument("--starts", type=int, default=4, help="starts of the exact reference")
    args = ap.parse_args()

    planner = Planner(None)
    rows = []
    for k in range(args.kmin, args.kmax + 1):
        # seed offset per k: the counts do not share draws
        tasks = tasks_with(k, args.n, args.seed * 1000 + k)
        planner.plan(tasks[0], "refine")  # warm-up: this structure's solvers are built
        solve(tasks[0])
        reference = []
        for p in tasks:
            best = solve(p, starts=args.starts)
            reference.append(best.t_f if is_feasible(verify(p, best), best) else None)
        solved = [i for i, t in enumerate(reference) if t is not None]
        for mode in MODES:
            lat, ok, fell, answers, t_f = [], [], [], Counter(), []
            for p in tasks:
                began = time.perf_counter()
                traj = planner.plan(p, mode)
                lat.append(time.perf_counter() - began)
                ok.append(is_feasible(verify(p, traj), traj))
                answers[traj.plan.answered_by] += 1
                fell.append(traj.plan.answered_by == "fallback")
                t_f.append(traj.t_f)
            nofb = [ok[i] and not fell[i] for i in solved]
            gaps = [t_f[i] / reference[i] - 1 for i in solved if ok[i]]
            rows.append(
                {
                    "k": k,
                    "mode": mode,
                    "n": len(tasks),
                    "solved": len(solved),
                    "ok": ok,
                    "lat": lat,
                    "answers": answers,
                    "gaps": gaps,
                    "solved_idx": solved,
                    "nofb_pct": 100 * np.mean(nofb) if nofb else float("nan"),
                }
            )
            print(f"k={k} {mode}: done", file=sys.stderr, flush=True)
    print(
        "| circles | mode | tasks | solved by reference | verified % w/o fallback | "
        "verified % with fallback | answered_by | gap median % | gap p95 % | latency median ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(row_text(r))


def row_text(r: dict) -> str:
    """One markdown table row."""
    solved = r["solved_idx"]
    with_fb = 100 * np.mean([r["ok"][i] for i in solved]) if solved else float("nan")
    return (
        f"| {r['k']} | {r['mode']} | {r['n']} | {r['solved']} | "
        f"{r['nofb_pct']:.0f} | {with_fb:.0f} | "
        f"{', '.join(f'{a} {c}' for a, c in sorted(r['answers'].items()))} | "
        f"{100 * pct(r['gaps'], 50):.2f} | {100 * pct(r['gaps'], 95):.2f} | "
        f"{1e3 * np.median(r['lat']):.0f} |"
    )


if __name__ == "__main__":
    main()
