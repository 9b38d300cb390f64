"""Time the exact OCP (`armtraj.exact.solve`) on a seeded sample of `hera-reach` tasks.

Prints the median and p95 wall time per solve, tasks per second, the status counts and the
verifier's pass rate, for each `OCPConfig.lazy_body` setting (by default both, each task
solved with each in turn, and how often they agree on t_f). The one-off OCP build of each
problem structure (number of circles, with and without the body) is measured separately
(``ocp_for`` per structure before the timed loop) and excluded from the solve times, as is
the compiled NLP's one-off build (waited for; ``ARMTRAJ_CODEGEN=kernels`` times the VM).

Usage::

    python bench/bench_exact.py --n 50 --seed 0 --starts 1 [--lazy-body both] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import platform
import time
from collections import Counter
from dataclasses import asdict, dataclass, replace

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
    #: `OCPConfig.lazy_body` settings to time, each task solved with each in turn
    lazy_body: tuple[bool, ...] = (True, False)

    def __post_init__(self) -> None:
        if self.n < 1 or self.starts < 1 or not self.lazy_body:
            raise ValueError("BenchConfig: n >= 1, starts >= 1 and a lazy_body setting required")


def run(cfg: BenchConfig) -> dict:
    """Solve and verify every task with each setting; medians, percentiles, status counts,
    tasks per second, build times, and how often the settings agree on t_f."""
    dist = get_distribution(cfg.distribution)
    problems = dist.samples(cfg.seed, cfg.n)
    configs = {lazy: OCPConfig(lazy_body=lazy) for lazy in cfg.lazy_body}
    # Build each structure's IPOPT solver once up front, for every setting (solve reuses the
    # cached one), timed apart: with and without the body's rows.
    build, compiled = {}, []
    for k in sorted({len(p.circles) for p in problems}):
        example = next(p for p in problems if len(p.circles) == k)
        for body in {example.body, None}:
            began = time.perf_counter()
            ocps = [ocp_for(replace(Structure.of(example), body=body), c) for c in configs.values()]
            for ocp in ocps:
                ocp.solver  # noqa: B018
            name = f"{k}{'' if body else ' (no body)'}"
            build[name] = (time.perf_counter() - began) / len(configs)
            # the compiled NLP is timed, not its one-off build (ARMTRAJ_CODEGEN=kernels: the VM)
            compiled += [ocp.wait_compiled() for ocp in ocps]
    times = {lazy: [] for lazy in configs}
    answers: dict[bool, list] = {lazy: [] for lazy in configs}
    for problem in problems:  # the settings interleaved: both see the same machine
        for lazy, config in configs.items():
            began = time.perf_counter()
            traj = solve(problem, starts=cfg.starts, config=config)
            times[lazy].append(time.perf_counter() - began)
            ok = traj.status == "ok" and is_feasible(verify(problem, traj), traj)
            answers[lazy].append((traj.status, traj.t_f if ok else None))
    res: dict = {"config": asdict(cfg), "machine": platform.processor() or platform.machine()}
    res["nlp"] = "compiled" if all(compiled) else "vm" if not any(compiled) else "mixed"
    for lazy in configs:
        t = np.asarray(times[lazy])
        statuses = Counter(status for status, _ in answers[lazy])
        ok = statuses.get("ok", 0)
        feasible = sum(t_f is not None for _, t_f in answers[lazy])
        res[f"lazy_body={lazy}"] = {
            "median_s": float(np.median(t)),
            "p95_s": float(np.percentile(t, 95)),
            "max_s": float(t.max()),
            "tasks_per_s": float(len(t) / t.sum()),
            "statuses": dict(statuses),
            "t_f_sum_ok": float(sum(t_f for _, t_f in answers[lazy] if t_f is not None)),
            "verified_feasible": int(feasible),
            "verifier_pass_rate_of_ok": feasible / ok if ok else None,
        }
    if len(configs) == 2:
        pairs = [(a, b) for (_, a), (_, b) in zip(*answers.values(), strict=True) if a and b]
        rel = np.array([a / b - 1 for a, b in pairs])
        res["t_f_agreement"] = {
            "both_feasible": len(pairs),
            "equal_to_1e-4": int(np.sum(np.abs(rel) <= 1e-4)),
            "first_faster_by_more": int(np.sum(rel < -1e-4)),
            "first_slower_by_more": int(np.sum(rel > 1e-4)),
        }
    res["build_s"] = {k: round(v, 3) for k, v in build.items()}
    return res


def main() -> None:
    """Run the benchmark and print its summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--starts", type=int, default=1)
    parser.add_argument("--distribution", default="hera-reach")
    parser.add_argument(
        "--lazy-body",
        choices=("both", "on", "off"),
        default="both",
        help="OCPConfig.lazy_body setting(s) to time (both: each task with each, interleaved)",
    )
    parser.add_argument("--json", help="also write the result here")
    args = parser.parse_args()
    lazy = {"both": (True, False), "on": (True,), "off": (False,)}[args.lazy_body]
    cfg = BenchConfig(args.n, args.seed, args.starts, args.distribution, lazy)
    res = run(cfg)
    print(
        f"exact solve, {cfg.n} {cfg.distribution} tasks (seed {cfg.seed}, starts {cfg.starts}), "
        f"NLP {res['nlp']}"
    )
    for setting in lazy:
        r = res[f"lazy_body={setting}"]
        print(f"lazy_body={setting}")
        print(f"  median {r['median_s']:.3f} s   p95 {r['p95_s']:.3f} s   max {r['max_s']:.3f} s")
        print(f"  {r['tasks_per_s']:.3f} tasks/s   status counts {r['statuses']}")
        rate = r["verifier_pass_rate_of_ok"]
        print(
            f"  verifier: {r['verified_feasible']} of {r['statuses'].get('ok', 0)} 'ok' "
            f"trajectories feasible"
            + (f" ({100 * rate:.1f}%)" if rate is not None else "")
            + f"   sum of t_f over them {r['t_f_sum_ok']:.4f} s"
        )
    if len(lazy) == 2:
        on, off = res["lazy_body=True"], res["lazy_body=False"]
        print(
            f"lazy/full: median {on['median_s'] / off['median_s']:.3f}x, "
            f"tasks/s {on['tasks_per_s'] / off['tasks_per_s']:.2f}x; t_f {res['t_f_agreement']}"
        )
    print(f"  one-off IPOPT build per structure (s): {res['build_s']}")
    if args.json:
        write_json(args.json, res)


if __name__ == "__main__":
    main()
