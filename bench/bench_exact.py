"""Time the exact OCP (`armtraj.exact.solve`) on a seeded sample of `hera-reach` tasks.

Prints the median and p95 wall time per solve, the status counts and the verifier's pass
rate. The one-off OCP build of each problem structure (number of circles) is measured
separately (``ocp_for`` per structure before the timed loop) and excluded from the solve
times.

Usage::

    python bench/bench_exact.py --n 50 --seed 0 --starts 1 [--json OUT.json]
"""

from __future__ import annotations

import argparse
import platform
import time
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.io import write_json
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import ocp_for


@dataclass(frozen=True)
class BenchConfig:
    """What to time."""

    n: int = 50  #: number of tasks
    seed: int = 0  #: distribution seed; task i is sample (seed, i)
    starts: int = 1  #: multi-start count passed to solve
    distribution: str = "hera-reach"  #: task distribution name or file

    def __post_init__(self) -> None:
        if self.n < 1 or self.starts < 1:
            raise ValueError("BenchConfig: n >= 1 and starts >= 1 required")


def run(cfg: BenchConfig) -> dict:
    """Solve and verify every task; medians, percentiles, status counts and build times."""
    dist = get_distribution(cfg.distribution)
    problems = dist.samples(cfg.seed, cfg.n)
    # Build each structure's OCP once up front (solve reuses the cached one), timed apart.
    build = {}
    for k in sorted({len(p.circles) for p in problems}):
        example = next(p for p in problems if len(p.circles) == k)
        began = time.perf_counter()
        ocp_for(Structure.of(example), OCPConfig())
        build[k] = time.perf_counter() - began
    times, statuses, feasible, t_f_sum = [], Counter(), 0, 0.0
    for problem in problems:
        began = time.perf_counter()
        traj = solve(problem, starts=cfg.starts)
        times.append(time.perf_counter() - began)
        statuses[traj.status] += 1
        if traj.status == "ok":
            t_f_sum += traj.t_f
            feasible += is_feasible(verify(problem, traj), traj)
    times = np.asarray(times)
    ok = statuses.get("ok", 0)
    return {
        "config": asdict(cfg),
        "machine": platform.processor() or platform.machine(),
        "median_s": float(np.median(times)),
        "p95_s": float(np.percentile(times, 95)),
        "mean_s": float(times.mean()),
        "max_s": float(times.max()),
        "statuses": dict(statuses),
        "t_f_sum_ok": t_f_sum,
        "verified_feasible": int(feasible),
        "verifier_pass_rate_of_ok": feasible / ok if ok else None,
        "build_s": {str(k): round(v, 3) for k, v in build.items()},
    }


def main() -> None:
    """Run the benchmark and print its summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--starts", type=int, default=1)
    parser.add_argument("--distribution", default="hera-reach")
    parser.add_argument("--json", help="also write the result here")
    args = parser.parse_args()
    cfg = BenchConfig(args.n, args.seed, args.starts, args.distribution)
    res = run(cfg)
    print(f"exact solve, {cfg.n} {cfg.distribution} tasks (seed {cfg.seed}, starts {cfg.starts})")
    print(f"  median {res['median_s']:.3f} s   p95 {res['p95_s']:.3f} s   max {res['max_s']:.3f} s")
    print(f"  status counts {res['statuses']}   sum of t_f over ok {res['t_f_sum_ok']!r} s")
    rate = res["verifier_pass_rate_of_ok"]
    print(
        f"  verifier: {res['verified_feasible']} of {res['statuses'].get('ok', 0)} 'ok' "
        f"trajectories feasible" + (f" ({100 * rate:.1f}%)" if rate is not None else "")
    )
    print(f"  one-off OCP build per circle count (s): {res['build_s']}")
    if args.json:
        write_json(args.json, res)


if __name__ == "__main__":
    main()
