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
from dataclasses import dataclass

import numpy as np

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.dataset import DatasetIndex, load_record
from armtraj.planner.pipeline import Planner, PlannerConfig
from armtraj.problem import Problem

#: The table's columns after the model's own.
COLUMNS = "verified % | gap median % | gap p95 % | gap max % | median ms | won by"


@dataclass(frozen=True)
class SplitResult:
    """One model's plans of a split's solved records."""

    heads: int  #: the model's heads
    records: int
    verified: int
    gaps: np.ndarray  #: % over the record's exact t_f, of the verified plans
    latency: np.ndarray  #: s per plan
    sources: dict[str, int]  #: which hypothesis won, over the verified plans

    def cells(self) -> str:
        """The table's cells of `COLUMNS`."""
        g = self.gaps
        won = ", ".join(f"{k} {v}" for k, v in sorted(self.sources.items()))
        return (
            f"{100 * self.verified / self.records:.1f} | {np.median(g):.2f} | "
            f"{np.percentile(g, 95):.2f} | {g.max():.2f} | "
            f"{1e3 * np.median(self.latency):.1f} | {won}"
        )


def split_records(data: str, split: str, limit: int | None) -> list[tuple[Problem, float]]:
    """The split's solved records (at most ``limit``): each task and its exact t_f."""
    index = DatasetIndex(data, split)
    size = index.job.shard_size
    records = []
    for shard, row in index.rows[:limit]:
        problem, traj, _ = load_record(data, shard * size + row)
        records.append((problem, traj.t_f))
    return records


def plan_split(model: str | None, records: list[tuple[Problem, float]], mode: str) -> SplitResult:
    """Plan every record with ``model`` (None: the shipped one), verified by the reference."""
    planner = Planner(model, PlannerConfig(fallback=False))
    for problem, _ in records[:3]:  # warm-up: solvers and kernels built before timing
        planner.plan(problem, mode)
    gaps, latency, verified, sources = [], [], 0, {}
    for problem, best in records:
        began = time.perf_counter()
        traj = planner.plan(problem, mode)
        latency.append(time.perf_counter() - began)
        if is_feasible(verify(problem, traj), traj):
            verified += 1
            gaps.append(100 * (traj.t_f / best - 1))
            sources[traj.plan.source] = sources.get(traj.plan.source, 0) + 1
    return SplitResult(
        planner.net.cfg.heads,
        len(records),
        verified,
        np.asarray(gaps),
        np.asarray(latency),
        sources,
    )


def main() -> None:
    """Plan the split's solved records with every model; print one row per model."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--models", nargs="+", default=["shipped"])
    ap.add_argument("--split", default="val", choices=("train", "val", "test"))
    ap.add_argument("--mode", default="project", choices=("project", "refine"))
    ap.add_argument("--limit", type=int, default=None, help="at most this many records")
    args = ap.parse_args()

    records = split_records(args.data, args.split, args.limit)
    print(f"{args.data} {args.split}: {len(records)} solved records, mode {args.mode}")
    print(f"| model | heads | {COLUMNS} |")
    print("|---" * (2 + COLUMNS.count("|") + 1) + "|")
    for name in args.models:
        model = None if name == "shipped" else name
        result = plan_split(model, records, args.mode)
        print(f"| {name} | {result.heads} | {result.cells()} |", flush=True)


if __name__ == "__main__":
    main()
