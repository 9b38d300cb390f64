"""The planner's fast check against the reference verifier, on thousands of trajectories.

DESIGN.md lets a faster check stand in for `armtraj.verify` inside the planner only if it is
at least as strict: it must never pass a trajectory that the reference rejects. This script
measures that on trajectories near the boundary of feasibility, where the two could disagree:
the dataset's optimal trajectories (they run at the speed and torque limits), the same with
torques scaled by -0.01% to +0.05% and jittered (torque and goal near misses), with each circle
grown to just below or just beyond the trajectory's closest approach (circle near misses,
±0.05 to ±0.2 mm), and the planner's projected candidates for the same tasks run 0.1% to
0.3% faster (speed near misses: they cruise at their speed limits with torque to spare).

    python bench/bench_fastcheck.py --data data/hera-reach-3k --n 500
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from armtraj.check.fastcheck import FastChecker
from armtraj.check.verifier import simulate, verify
from armtraj.datagen.dataset import load_record
from armtraj.geometry import circle_gaps
from armtraj.problem import InputError

TORQUE_SCALES = (1.0, 0.99999, 0.9999, 1.0005)
TIME_SCALES = (1.0, 0.999, 0.998, 0.997)
RADIUS_OFFSETS = (-2e-4, -5e-5, 5e-5, 2e-4)  # m beyond the closest approach


def variants(problem, traj, rng):
    """(label, problem, trajectory) near misses of one optimal trajectory."""
    for scale in TORQUE_SCALES:
        jitter = 1 + 1e-3 * rng.standard_normal(traj.tau.shape) if scale != 1.0 else 1.0
        yield f"torque x{scale}", problem, replace(traj, tau=traj.tau * scale * jitter)
    if not problem.circles:
        return
    _, states = simulate(problem, traj)
    gaps = circle_gaps(problem.arm, states[:, : problem.arm.n], problem.circles_array)
    j = int(np.argmin(gaps.min(axis=(0, 1))))
    closest = float(gaps.min(axis=(0, 1))[j])
    for offset in RADIUS_OFFSETS:
        circles = list(problem.circles)
        x, y, r = circles[j]
        circles[j] = (x, y, r + closest + offset)
        try:
            grown = replace(problem, circles=tuple(circles))
        except InputError:  # the grown circle covers the start or goal pose
            continue
        yield f"circle {offset * 1e3:+.2f} mm", grown, traj


def sped_up(traj, k: float):
    """The same path k times as long in time: speeds / k, torques / k^2 (HERA: no gravity)."""
    return replace(traj, t=traj.t * k, qd=traj.qd / k, tau=traj.tau / k**2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a dataset folder (armtraj datagen)")
    ap.add_argument("--n", type=int, default=500, help="dataset records to take variants of")
    ap.add_argument("--seed", type=int, default=0, help="seed of the torque jitter")
    args = ap.parse_args()

    from armtraj.planner.pipeline import Planner, PlannerConfig

    planner = Planner(config=PlannerConfig(fallback=False))
    rng = np.random.default_rng(args.seed)
    checkers: dict = {}
    counts = {"both pass": 0, "both reject": 0, "fast rejects only": 0, "fast passes only": 0}
    by_label: dict[str, list[int]] = {}
    fast_s, ref_s = [], []
    false_passes = []
    for index in range(args.n):
        problem, traj, _ = load_record(args.data, index)
        if traj is None or not len(traj.t):
            continue
        key = (problem.arm, traj.n_intervals)
        if key not in checkers:
            checkers[key] = FastChecker(problem.arm, traj.n_intervals)
        candidate = planner.plan(problem, "project")
        planned = [
            (f"planned, time x{k}", problem, sped_up(candidate, k))
            for k in TIME_SCALES
            if candidate.n_intervals == traj.n_intervals
        ]
        for label, p, t in [*variants(problem, traj, rng), *planned]:
            began = time.perf_counter()
            fast = checkers[key].check(p, t).feasible
            fast_s.append(time.perf_counter() - began)
            began = time.perf_counter()
            ref = verify(p, t).feasible
            ref_s.append(time.perf_counter() - began)
            name = {
                (True, True): "both pass",
                (False, False): "both reject",
                (False, True): "fast rejects only",
                (True, False): "fast passes only",
            }[(fast, ref)]
            counts[name] += 1
            tally = by_label.setdefault(label, [0, 0, 0])
            tally[0] += 1
            tally[1] += ref
            tally[2] += fast
            if fast and not ref:
                false_passes.append((index, label))
        if (index + 1) % 50 == 0:
            print(f"{index + 1}/{args.n} records, {sum(counts.values())} checks", file=sys.stderr)

    total = sum(counts.values())
    print(f"{total} trajectories from {args.n} records of {args.data}")
    print("| outcome | count | share % |")
    print("|---|---|---|")
    for name, c in counts.items():
        print(f"| {name} | {c} | {100 * c / total:.2f} |")
    print("| variant | trajectories | reference passes | fast check passes |")
    print("|---|---|---|---|")
    for label, (n, ref, fast) in by_label.items():
        print(f"| {label} | {n} | {ref} | {fast} |")
    agreement = (counts["both pass"] + counts["both reject"]) / total
    print(
        f"agreement {100 * agreement:.2f} %; fast check passes that the reference rejects: "
        f"{counts['fast passes only']} (must be 0) {false_passes[:10]}"
    )
    print(
        f"time per check: fast median {1e3 * np.median(fast_s):.2f} ms, "
        f"reference median {1e3 * np.median(ref_s):.1f} ms "
        f"({np.median(ref_s) / np.median(fast_s):.0f}x)"
    )


if __name__ == "__main__":
    main()
