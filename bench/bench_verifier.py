"""The reference verifier's cost with and without its proof between grid samples.

`armtraj.verify` checks a 21-point-per-interval grid and then proves every geometric and
speed constraint between the samples (interval bounds, subdividing where needed). This
script times both on the same trajectories, in one run, alternating the two per call:

- *solved*: hera-reach tasks solved by the exact OCP (50 intervals, at the speed limits,
  near the body and circles): the typical dataset and eval trajectory;
- *near misses*: the same with each closest circle grown to 0.05 mm short of the closest
  approach seen on the grid, where the proof has to subdivide;
- *coarse*: 3-interval rest-to-rest swings of 0.1 s (a coarse grid: 5 ms between samples),
  with and without a circle near the tool's path.

It prints per-group medians (ms), the ratio new/old, the subdivisions the proof needed and
every verdict that differs (the grid alone passing what the proof rejects).

    python bench/bench_verifier.py --n 20
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from armtraj.arm import joint_positions_np
from armtraj.check.verifier import VerifyConfig, simulate, verify
from armtraj.datagen.distributions import get_distribution
from armtraj.errors import InputError
from armtraj.geometry import circle_gaps
from armtraj.ocp.exact import solve
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

OLD = VerifyConfig(prove_between=False)
NEW = VerifyConfig()


def solved(seed: int, n: int):
    problems = get_distribution("hera-reach").samples(seed, n)
    for i, problem in enumerate(problems):
        traj = solve(problem)
        print(f"solved {i + 1}/{n}: {traj.status}", file=sys.stderr)
        if traj.status == "ok":
            yield problem, traj


def near_miss(problem: Problem, traj: Trajectory) -> Problem | None:
    """The closest circle grown to 0.05 mm short of the grid's closest approach."""
    if not problem.circles:
        return None
    _, states = simulate(problem, traj)
    gaps = circle_gaps(problem.arm, states[:, : problem.arm.n], problem.circles_array)
    per_circle = gaps.min(axis=(0, 1))
    j = int(np.argmin(per_circle))
    circles = list(problem.circles)
    x, y, r = circles[j]
    circles[j] = (x, y, r + float(per_circle[j]) - 5e-5)
    try:
        return replace(problem, circles=tuple(circles))
    except InputError:
        return None


def coarse(count: int):
    """3 intervals of 0.1 s on HERA, the last torque bringing the arm to rest."""
    base = Problem.from_dict(
        {
            "schema": "armtraj.problem/1",
            "arm": "hera",
            "start": [2.356, 0.0],
            "goal": [2.356, 0.0],
            "body": None,
            "clearance": 0.0,
        }
    )
    model = base.arm.model
    rng = np.random.default_rng(1)

    def flow(x, tau, duration=0.1):
        sol = solve_ivp(
            lambda _t, s: model.rhs(s, tau), (0, duration), x, method="DOP853", rtol=1e-12
        )
        return sol.y[:, -1]

    for _ in range(count):
        t1, t2 = rng.uniform(0.1, 0.25, 2) * np.array([1.0, -1.0]) * rng.choice([-1, 1])
        tau = [np.array([t1, 0.7 * t1]), np.array([t2, 0.7 * t2])]
        x = np.array([2.356, 0.0, 0.0, 0.0])
        knots = [x]
        for k in range(2):
            knots.append(flow(knots[-1], tau[k]))
        last = knots[-1]
        brake = fsolve(lambda u, last=last: flow(last, u)[2:], -tau[0] - tau[1], xtol=1e-13)
        knots.append(flow(knots[-1], brake))
        knots = np.array(knots)
        traj = Trajectory(
            t=0.1 * np.arange(4), q=knots[:, :2], qd=knots[:, 2:], tau=np.array([*tau, brake])
        )
        free = replace(base, goal=tuple(knots[-1, :2]))
        yield free, traj
        # A 1 mm circle beside the tool's path between two grid samples.
        _, states = simulate(free, traj, VerifyConfig(points_per_interval=41))
        tool = joint_positions_np(free.arm, states[:, :2])[:, -1]
        k = 41 + 21  # interval 1, between its grid samples 10 and 11
        try:
            beside = replace(free, circles=((*tool[k] + [0.0015, 0.0], 0.001),))
        except InputError:  # the circle covers the start or goal pose
            continue
        yield beside, traj


def timed(problem, traj, cfg, repeats: int):
    best, report = np.inf, None
    for _ in range(repeats):
        began = time.perf_counter()
        report = verify(problem, traj, cfg)
        best = min(best, time.perf_counter() - began)
    return best, report


def run_group(name: str, cases, repeats: int) -> None:
    old_s, new_s, splits, differ = [], [], [], []
    for i, (problem, traj) in enumerate(cases):
        # Alternate the order so that neither side always runs on a warm cache.
        pair = [(OLD, "old"), (NEW, "new")][:: 1 if i % 2 == 0 else -1]
        results = {label: timed(problem, traj, cfg, repeats) for cfg, label in pair}
        (to, ro), (tn, rn) = results["old"], results["new"]
        old_s.append(to)
        new_s.append(tn)
        splits.append(rn.subdivisions)
        if ro.feasible != rn.feasible:
            differ.append((i, rn.reason))
    if not old_s:
        print(f"| {name} | 0 | | | | | |")
        return
    old, new = np.median(old_s), np.median(new_s)
    ratio = np.median(np.array(new_s) / np.array(old_s))
    print(
        f"| {name} | {len(old_s)} | {1e3 * old:.1f} | {1e3 * new:.1f} | {new / old:.2f} | "
        f"{ratio:.2f} | {np.median(splits):.0f} / {max(splits)} | {len(differ)} |"
    )
    for i, reason in differ[:5]:
        print(f"|   #{i}: the grid alone passes, the proof: {reason} | | | | | | | |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="hera-reach tasks to solve (about 2 s each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--coarse", type=int, default=6, help="coarse swings (each with a twin)")
    ap.add_argument("--repeats", type=int, default=3, help="timings per call (the best is kept)")
    args = ap.parse_args()
    cases = list(solved(args.seed, args.n))
    misses = [(p, t) for p, t in ((near_miss(p, t), t) for p, t in cases) if p is not None]
    groups = [("solved hera-reach", cases), ("circle near misses", misses)]
    groups.append(("coarse 3 x 0.1 s", list(coarse(args.coarse))))
    if cases:
        verify(*cases[0])  # build the interval model once, outside the timing
    print("verify(): the grid only (old: prove_between=False) against grid + proof (new)")
    print(
        "| trajectories | n | old median ms | new median ms | ratio of medians | "
        "median ratio | subdivisions median / max | verdicts differ |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, group in groups:
        run_group(name, group, args.repeats)


if __name__ == "__main__":
    main()
