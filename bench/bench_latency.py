"""The planner's latency by stage on seeded hera-reach tasks, without the exact reference.

For comparing two commits quickly (run it in each checkout, on the same machine, one after
the other): `bench_planner.py` times the same stages but solves every task exactly first.
The fallback is off, so both time the planner itself; the t_f of every answer is written to
``--json`` so that two runs can be compared task by task. Wall and process time are both
printed: process time is what the planner itself spent, and it drifts far less when other
jobs share the machine.

    python bench/bench_latency.py --n 100 --seed 0 --json /tmp/latency.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from armtraj.datagen.distributions import get_distribution
from armtraj.io import write_json
from armtraj.planner.pipeline import PlannerConfig, load_planner


def main() -> None:
    """Plan every task in each mode; print the medians and write the answers."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modes", default="project,refine")
    ap.add_argument("--warmup", type=int, default=12, help="tasks planned first, untimed")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument(
        "--optimise-paths",
        type=int,
        default=PlannerConfig.optimise_paths,
        help="PlannerConfig.optimise_paths (0: project mode without the path optimiser)",
    )
    args = ap.parse_args()
    config = PlannerConfig(fallback=False, optimise_paths=args.optimise_paths)
    planner = load_planner(None, config)
    tasks = get_distribution("hera-reach").samples(args.seed, args.n)
    modes = args.modes.split(",")
    for p in tasks[: args.warmup]:  # build every structure's kernels and solvers
        for mode in modes:
            planner.plan(p, mode=mode)
    out = {}
    for mode in modes:
        wall, cpu, stages, t_f = [], [], {}, []
        for p in tasks:
            began, began_cpu = time.perf_counter(), time.process_time()
            traj = planner.plan(p, mode=mode)
            wall.append(time.perf_counter() - began)
            cpu.append(time.process_time() - began_cpu)
            t_f.append(traj.t_f if traj.status == "ok" else None)
            for key, value in traj.plan.stages.items():
                stages.setdefault(key, []).append(value)
        out[mode] = {
            "median_ms": 1e3 * float(np.median(wall)),
            "p95_ms": 1e3 * float(np.percentile(wall, 95)),
            "cpu_median_ms": 1e3 * float(np.median(cpu)),
            "cpu_p95_ms": 1e3 * float(np.percentile(cpu, 95)),
            "stage_median_ms": {k: 1e3 * float(np.median(v)) for k, v in stages.items()},
            "t_f": t_f,
        }
        medians = out[mode]["stage_median_ms"]
        stage = ", ".join(f"{k.removesuffix('_s')} {v:.2f}" for k, v in medians.items())
        print(
            f"{mode}: median {out[mode]['median_ms']:.2f} ms, p95 {out[mode]['p95_ms']:.2f} ms "
            f"(process time {out[mode]['cpu_median_ms']:.2f}, {out[mode]['cpu_p95_ms']:.2f}); "
            f"stage medians ms: {stage}; answered {sum(t is not None for t in t_f)}/{len(t_f)}"
        )
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
