"""The infeasibility certificate on a dataset: how often it proves, and that it is never wrong.

`armtraj.certify.proves_disconnected` claims a proof: start and goal in different components
of the free configuration space. It must therefore never fire on a task that has a feasible
trajectory. This script runs it on every task of a dataset (records with a verified exact
solution are the witnesses) and prints, per dataset status, how many tasks it proved
unreachable, with the time per call. Exit code 1 if it ever proved a solved task unreachable.

    python bench/bench_certify.py --data data/hera-reach-3k
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

import numpy as np

from armtraj.certify import proves_disconnected
from armtraj.datagen.dataset import load_record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a dataset folder (armtraj datagen)")
    ap.add_argument("--n", type=int, default=None, help="first n records (default: all)")
    args = ap.parse_args()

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
