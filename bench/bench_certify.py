"""The infeasibility certificate: how often it proves, and that it is never wrong.

`armtraj.certify.proves_disconnected` claims a proof: start and goal in different components
of the free configuration space. It must therefore never fire on a task that has a feasible
trajectory. With ``--data`` this script runs it on every task of a dataset (records with a
verified exact solution are the witnesses) and prints, per dataset status, how many tasks it
proved unreachable, with the time per call. With ``--distribution`` it draws fresh tasks and
cross-checks every proof against an independent, sampled map of the true free space (poses on
a fine grid, the exact clearance of each, periodic labelling): a sampled connection between
start and goal would contradict the proof. Exit code 1 on any contradiction.

    python bench/bench_certify.py --data data/hera-reach-3k
    python bench/bench_certify.py --distribution hera-anystart --seed 11 --n 1500
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

import numpy as np
from scipy import ndimage

from armtraj.check.certificate import proves_disconnected
from armtraj.datagen.dataset import load_record
from armtraj.datagen.distributions import get_distribution
from armtraj.geometry import pose_clearance


def sampled_connected(problem, cells: int) -> bool:
    """Start and goal connected on a cells x cells map of pose centres with clearance >= 0
    (neighbours and corners, the map tiled 3 x 3 for the periodic angles): not a proof either
    way, an independent witness against the certificate."""
    angles = -np.pi + (np.arange(cells) + 0.5) * 2 * np.pi / cells
    poses = np.stack(np.meshgrid(angles, angles, indexing="ij"), -1).reshape(-1, 2)
    free = pose_clearance(problem.arm, poses, problem.circles_array, problem.body) >= 0
    labels, _ = ndimage.label(np.tile(free.reshape(cells, cells), (3, 3)), np.ones((3, 3), bool))

    def cell(q):
        return [int(np.mod(x + np.pi, 2 * np.pi) / (2 * np.pi) * cells) % cells for x in q]

    (a1, a2), (b1, b2) = cell(problem.start), cell(problem.goal)
    start = labels[cells + a1, cells + a2]
    goals = {labels[i * cells + b1, j * cells + b2] for i in range(3) for j in range(3)}
    return bool(start) and start in goals


def fresh_draws(name: str, seed: int, n: int, cells: int) -> None:
    """Certify fresh draws and cross-check every proof against the sampled map; print counts."""
    tasks = get_distribution(name).samples(seed, n)
    proved, times, contradicted = 0, [], []
    for k, problem in enumerate(tasks):
        began = time.perf_counter()
        if proves_disconnected(problem):
            times.append(time.perf_counter() - began)
            proved += 1
            if sampled_connected(problem, cells):
                contradicted.append(k)
        else:
            times.append(time.perf_counter() - began)
    print(f"{name} seed {seed}: {n} fresh tasks, {proved} proved unreachable")
    print(
        f"time per call: median {1e3 * np.median(times):.2f} ms, "
        f"p95 {1e3 * np.percentile(times, 95):.2f} ms"
    )
    if contradicted:
        print(f"CONTRADICTED by the sampled {cells} x {cells} map: tasks {contradicted}")
        sys.exit(1)
    print(f"no proof contradicted by the sampled {cells} x {cells} map of the free space")


def main() -> None:
    """The certificate on every task of a dataset, or on fresh draws (see the module)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = ap.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="a dataset folder (armtraj datagen)")
    source.add_argument("--distribution", help="draw fresh tasks from this distribution")
    ap.add_argument("--n", type=int, default=None, help="tasks (default: all records; 1500)")
    ap.add_argument("--seed", type=int, default=11, help="of the fresh draws")
    ap.add_argument("--cells", type=int, default=360, help="of the sampled map per angle")
    args = ap.parse_args()
    if args.distribution:
        fresh_draws(args.distribution, args.seed, args.n or 1500, args.cells)
        return

    counts: Counter = Counter()
    times, wrong = [], []
    index = 0
    while args.n is None or index < args.n:
        try:
            problem, traj, info = load_record(args.data, index)
        except IndexError:
            break
        index += 1
        if problem is None:
            continue
        began = time.perf_counter()
        proved = proves_disconnected(problem)
        times.append(time.perf_counter() - began)
        counts[info["status"], proved] += 1
        if proved and info["status"] == "ok":
            wrong.append(index - 1)
    print(f"{args.data}: {len(times)} tasks")
    print("| dataset status | tasks | proved unreachable |")
    print("|---|---|---|")
    for status in sorted({s for s, _ in counts}):
        total = counts[status, True] + counts[status, False]
        print(f"| {status} | {total} | {counts[status, True]} |")
    print(
        f"time per call: median {1e3 * np.median(times):.2f} ms, "
        f"p95 {1e3 * np.percentile(times, 95):.2f} ms"
    )
    if wrong:
        print(f"WRONG: proved unreachable but solved: records {wrong}")
        sys.exit(1)
    print("never proved a solved task unreachable")


if __name__ == "__main__":
    main()
