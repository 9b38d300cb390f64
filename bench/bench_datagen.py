"""Datagen benchmark: tasks per second with 1 and 2 workers, and peak memory at two sizes.

    python bench/bench_datagen.py                 # hera-reach, 48 tasks, small size 12
    python bench/bench_datagen.py --n 96 --small 24 --json out.json

Each configuration runs in a fresh subprocess (so peak memory is its own): the job is the
real one (`run_job`: spawned worker pool, zarr shards, index). Two rates are printed:
``overall`` (tasks / wall time, OCP builds included) and ``steady`` (the second half of the
tasks over the time they took, after every worker has built its OCPs); CPU s/task is the
workers' CPU time per task (equal for 1 and 2 workers when the pool adds no overhead, so a
speedup below 2x then means the cores were busy with other work). Memory: the driver's
and the largest worker's peak RSS for a small and a large N (4x); it must not grow with N.
The machine is shared: the load average at the start and end is printed beside the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from armtraj.datagen.distributions import get_distribution
from armtraj.datagen.job import RunOptions, run_job
from armtraj.datagen.records import JobConfig
from armtraj.io import dumps, write_json


def child(args: argparse.Namespace) -> None:
    """One job in this process; prints one JSON line of timings and peak memory."""
    dist = get_distribution(args.distribution)
    job = JobConfig.create(dist.to_dict(), args.seed, args.n, args.starts, 60.0, args.shard_size)
    done: list[float] = []
    began = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_job(
            Path(tmp) / "ds",
            job,
            RunOptions(workers=args.workers, progress="none"),
            on_record=lambda _r: done.append(time.perf_counter() - began),
        )
    wall = time.perf_counter() - began
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    half = len(done) // 2
    steady = (len(done) - half) / (done[-1] - done[half - 1]) if half >= 1 else float("nan")
    print(
        dumps(
            {
                "workers": args.workers,
                "n": args.n,
                "wall_s": wall,
                "overall_tasks_per_s": len(done) / wall,
                "steady_tasks_per_s": steady,
                "driver_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "worker_peak_mb": kids.ru_maxrss / 1024,
                "worker_cpu_s_per_task": (kids.ru_utime + kids.ru_stime) / len(done),
                "counts": result["counts"],
            }
        )
    )


def run(args: argparse.Namespace, workers: int, n: int) -> dict:
    """One job in a fresh subprocess (its peak memory is its own); its JSON line."""
    cmd = [
        sys.executable,
        __file__,
        "--child",
        "--workers",
        str(workers),
        "--n",
        str(n),
        "--seed",
        str(args.seed),
        "--starts",
        str(args.starts),
        "--shard-size",
        str(args.shard_size),
        "--distribution",
        args.distribution,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        sys.exit(f"bench child failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    """Run the configurations and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--distribution", default="hera-reach")
    parser.add_argument(
        "--n",
        type=int,
        default=120,
        help="tasks of the rate runs and large size (enough to amortise each worker's OCP builds)",
    )
    parser.add_argument("--small", type=int, default=12, help="tasks of the small memory run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--starts", type=int, default=1)
    parser.add_argument("--shard-size", type=int, default=4)
    parser.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    load0 = os.getloadavg()
    one = run(args, 1, args.n)
    two = run(args, 2, args.n)
    small = run(args, 1, args.small)
    load1 = os.getloadavg()
    print(
        f"datagen bench: {args.distribution}, starts {args.starts}, seed {args.seed}, "
        f"shard size {args.shard_size}; load average {load0[0]:.1f} -> {load1[0]:.1f} "
        f"on {os.cpu_count()} CPUs"
    )
    print(
        f"{'run':<22}{'tasks/s overall':>16}{'tasks/s steady':>16}{'driver MB':>11}"
        f"{'worker MB':>11}{'CPU s/task':>12}"
    )
    for name, r in (
        (f"1 worker, N={args.n}", one),
        (f"2 workers, N={args.n}", two),
        (f"1 worker, N={args.small}", small),
    ):
        print(
            f"{name:<22}{r['overall_tasks_per_s']:>16.3f}{r['steady_tasks_per_s']:>16.3f}"
            f"{r['driver_peak_mb']:>11.1f}{r['worker_peak_mb']:>11.1f}"
            f"{r['worker_cpu_s_per_task']:>12.2f}"
        )
    speedup = {
        "overall": two["overall_tasks_per_s"] / one["overall_tasks_per_s"],
        "steady": two["steady_tasks_per_s"] / one["steady_tasks_per_s"],
    }
    growth = one["driver_peak_mb"] / small["driver_peak_mb"]
    print(
        f"speedup 2 vs 1 worker: overall {speedup['overall']:.2f}x, steady "
        f"{speedup['steady']:.2f}x (target >= 1.7x)"
    )
    print(
        f"driver peak memory N={args.n} / N={args.small}: {growth:.3f}x "
        f"(worker {one['worker_peak_mb'] / small['worker_peak_mb']:.3f}x); must not grow with N"
    )
    if args.json:
        write_json(
            args.json,
            {
                "one": one,
                "two": two,
                "small": small,
                "speedup": speedup,
                "driver_memory_ratio": growth,
                "load": [load0, load1],
            },
        )


if __name__ == "__main__":
    main()
