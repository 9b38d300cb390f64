"""Models against each other on a dataset's held-out split: how many heads (K) to plan with.

Each model plans every solved record of the split in one mode without the certificate, the
rescue and the exact fallback (so that the candidates alone are measured); feasibility is the
reference verifier's, the gap is to the record's own verified exact solution (the best of the
dataset's starts). ``shipped`` names the shipped model. One run, same tasks for every model:

    python bench/bench_heads.py --data data/hera-reach-10k \
        --models shipped runs/modes-h1 runs/modes-h4
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.dataset import DatasetIndex, load_record
from armtraj.planner.pipeline import Planner, PlannerConfig


def main() -> None:
    """Plan the split's solved records with every model; print one row per model."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--models", nargs="+", default=["shipped"])
    ap.add_argument("--split", default="val", choices=("train", "val", "test"))
    ap.add_argument("--mode", default="project", choices=("project", "refine"))
    ap.add_argument("--limit", type=int, default=None, help="at most this many records")
    args = ap.parse_args()

    index = DatasetIndex(args.data, args.split)
    job = index.job
    records = []
    for shard, row in index.rows[: args.limit]:
        problem, traj, _ = load_record(args.data, shard * job.shard_size + row)
        records.append((problem, traj.t_f))
    print(f"{args.data} {args.split}: {len(records)} solved records, mode {args.mode}")
    print(
        "| model | heads | verified % | gap median % | gap p95 % | gap max % | median ms | won by |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in args.models:
        planner = Planner(None if name == "shipped" else name, PlannerConfig(fallback=False))
        for problem, _ in records[:3]:  # warm-up: solvers and kernels built before timing
            planner.plan(problem, args.mode)
        gaps, latency, ok, sources = [], [], 0, {}
        for problem, best in records:
            began = time.perf_counter()
            traj = planner.plan(problem, args.mode)
            latency.append(time.perf_counter() - began)
            if is_feasible(verify(problem, traj), traj):
                ok += 1
                gaps.append(100 * (traj.t_f / best - 1))
                sources[traj.plan.source] = sources.get(traj.plan.source, 0) + 1
        g = np.asarray(gaps)
        won = ", ".join(f"{k} {v}" for k, v in sorted(sources.items()))
        print(
            f"| {name} | {planner.net.cfg.heads} | {100 * ok / len(records):.1f} | "
            f"{np.median(g):.2f} | {np.percentile(g, 95):.2f} | {g.max():.2f} | "
            f"{1e3 * np.median(latency):.1f} | {won} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
