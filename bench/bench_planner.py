"""The learned planner against the targets of DESIGN.md, on seeded hera-reach tasks it never saw.

One run measures, on the same tasks: the exact cold single start (the baseline of the
speed-up), the exact multi-start (the reference t_f), and the planner in each mode
(``raw``, ``project``, ``refine``) task by task and with ``plan_batch``. Feasibility is
always the reference verifier's. Medians and ratios come from this one run.

    python bench/bench_planner.py --n 200 --seed 7 --starts 8
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from armtraj.datagen.distributions import get_distribution
from armtraj.exact import solve
from armtraj.ocp import Structure
from armtraj.planner import MODES, Planner
from armtraj.verify import verify


def pct(values, q) -> float:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.percentile(values, q)) if values else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7, help="task seed (the shipped model's data: 1)")
    ap.add_argument("--starts", type=int, default=8, help="multi-start count of the reference")
    ap.add_argument("--model", default=None, help="run folder (default: the shipped model)")
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args()

    tasks = get_distribution("hera-reach").samples(args.seed, args.n)
    planner = Planner(args.model)
    one_per_structure = {Structure.of(p): p for p in tasks}
    for p in one_per_structure.values():  # warm-up: every solver is built before any timing
        planner.plan(p, "refine")
        solve(p)

    cold, reference = [], []
    for p in tasks:
        began = time.perf_counter()
        r = solve(p, starts=1)
        cold.append(time.perf_counter() - began)
        best = solve(p, starts=args.starts)
        ok = best.status == "ok" and verify(p, best).feasible
        reference.append(best.t_f if ok else None)
        print(f"exact {len(cold)}/{len(tasks)}: {best.status}", file=sys.stderr, flush=True)
    solvable = [i for i, t in enumerate(reference) if t is not None]
    cold_median = float(np.median(cold))

    rows = []
    for mode in MODES:
        lat, feas, nofb, gaps, viol, stages = [], [], [], [], [], []
        for i, p in enumerate(tasks):
            began = time.perf_counter()
            traj = planner.plan(p, mode)
            lat.append(time.perf_counter() - began)
            if not traj.extra.get("fallback"):
                stages.append(traj.extra.get("stages", {}))
            ok = traj.status == "ok" and verify(p, traj).feasible
            fb = bool(traj.extra.get("fallback"))
            if i in solvable:
                feas.append(ok)
                nofb.append(ok and not fb)
                if ok:
                    gaps.append(traj.t_f / reference[i] - 1)
            rejected = traj.extra.get("rejected", {}).get("check") if fb else None
            if rejected:
                viol.append(rejected.get("reason", ""))
        print(f"{mode}: done", file=sys.stderr, flush=True)
        began = time.perf_counter()
        planner.plan_batch(tasks, mode)
        batch_each = (time.perf_counter() - began) / len(tasks)
        row = {
            "mode": mode,
            "verified_pct": 100 * np.mean(feas),
            "verified_without_fallback_pct": 100 * np.mean(nofb),
            "latency_median_ms": 1e3 * np.median(lat),
            "latency_p95_ms": 1e3 * pct(lat, 95),
            "latency_median_solvable_ms": 1e3 * pct([lat[i] for i in solvable], 50),
            "latency_p95_solvable_ms": 1e3 * pct([lat[i] for i in solvable], 95),
            "stage_median_ms_without_fallback": {
                k: 1e3 * pct([s.get(k) for s in stages if k in s], 50)
                for k in sorted({k for s in stages for k in s})
            },
            "speedup_vs_exact_cold": cold_median / np.median(lat),
            "gap_median_pct": 100 * pct(gaps, 50),
            "gap_p95_pct": 100 * pct(gaps, 95),
            "plan_batch_ms_per_task": 1e3 * batch_each,
            "candidate_rejections": {
                k: sum(k in v for v in viol) for k in ("speed", "circle", "body", "goal", "torque")
            },
        }
        rows.append(row)

    print(
        f"hera-reach seed {args.seed}: {len(tasks)} tasks, {len(solvable)} solved by the exact "
        f"{args.starts}-start reference"
    )
    print(
        f"exact cold single start: median {1e3 * cold_median:.1f} ms, "
        f"p95 {1e3 * pct(cold, 95):.1f} ms"
    )
    print(
        "| mode | verified % | without fallback % | median ms | p95 ms | speed-up vs exact | "
        "gap median % | gap p95 % | plan_batch ms/task |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['mode']} | {r['verified_pct']:.1f} | {r['verified_without_fallback_pct']:.1f} | "
            f"{r['latency_median_ms']:.1f} | {r['latency_p95_ms']:.1f} | "
            f"{r['speedup_vs_exact_cold']:.1f}x | {r['gap_median_pct']:.2f} | "
            f"{r['gap_p95_pct']:.2f} | {r['plan_batch_ms_per_task']:.1f} |"
        )
    print("| mode | median ms (solved tasks) | p95 ms (solved tasks) | stage medians ms |")
    print("|---|---|---|---|")
    for r in rows:
        stage = ", ".join(
            f"{k.removesuffix('_s')} {v:.2f}"
            for k, v in r["stage_median_ms_without_fallback"].items()
        )
        print(
            f"| {r['mode']} | {r['latency_median_solvable_ms']:.1f} | "
            f"{r['latency_p95_solvable_ms']:.1f} | {stage} |"
        )
    for r in rows:
        print(
            f"{r['mode']}: candidates rejected by the fast check, by reason: "
            f"{r['candidate_rejections']}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "cold_median_s": cold_median,
                    "rows": rows,
                    "n": len(tasks),
                    "solvable": len(solvable),
                },
                f,
                indent=2,
            )


if __name__ == "__main__":
    main()
