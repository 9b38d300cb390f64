"""RL baseline against the exact OCP on seeded unseen tasks, judged by the reference verifier.

    python bench/bench_rl.py --model runs/sac-hera-reach --distribution hera-reach \
        --n 100 --seed 20240601 --starts 2 --out bench/out/rl-hera-reach.json

Reports the verified success rate of the policy's deterministic rollouts, the exact solver's,
the median ratio t_f(rl) / t_f(exact) on tasks both solve, and the policy's inference time per
step. Exact results are cached in ``--exact-cache`` (JSON lines), so ``--exact-only`` can solve
them ahead of time and a rerun reuses them. The policy never saw these tasks: training draws
tasks with fresh 31-bit seeds at index 0, and its held-out evaluation uses another seed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from armtraj.check.feasible import is_feasible
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.envs.baselines import load_policy, pd_policy, rollout
from armtraj.io import append_jsonl, dumps, read_jsonl, write_json
from armtraj.ocp.exact import solve


def _exact_rows(dist, name: str, seed: int, n: int, starts: int, cache: Path) -> dict[int, dict]:
    rows: dict[int, dict] = {}
    if cache.exists():
        for row in read_jsonl(cache):
            if (row["distribution"], row["seed"], row["starts"]) == (name, seed, starts):
                rows[row["index"]] = row
    cache.parent.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        if i in rows:
            continue
        problem = dist.sample(seed, i)
        traj = solve(problem, starts=starts)
        feasible = is_feasible(verify(problem, traj), traj)
        row = {
            "distribution": name,
            "seed": seed,
            "starts": starts,
            "index": i,
            "status": traj.status,
            "feasible": feasible,
            "t_f": traj.t_f if feasible else None,
            "solve_time_s": traj.solve_time_s,
        }
        append_jsonl(cache, row)
        rows[i] = row
    return rows


def main() -> None:
    """Solve (or reuse) the exact results, roll the policy out, print and write the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="run folder of `armtraj rl train`, or `pd` (reference)")
    parser.add_argument("--distribution", default="hera-reach")
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--seed", type=int, default=20_240_601)
    parser.add_argument("--starts", type=int, default=2, help="exact multi-start count")
    parser.add_argument("--exact-cache", default="bench/out/rl_exact_cache.jsonl")
    parser.add_argument("--exact-only", action="store_true", help="only solve (and cache) exact")
    parser.add_argument("--out", help="JSON report to write")
    args = parser.parse_args()

    import torch  # heavy: torch

    torch.set_num_threads(1)
    dist = get_distribution(args.distribution)
    exact = _exact_rows(dist, dist.name, args.seed, args.n, args.starts, Path(args.exact_cache))
    if args.exact_only:
        print(dumps({"exact_feasible": sum(r["feasible"] for r in exact.values())}))
        return
    if not args.model:
        parser.error("--model is required unless --exact-only")

    pd = args.model == "pd"
    policy = None if pd else load_policy(args.model)
    rows = []
    for i in range(args.n):
        problem = dist.sample(args.seed, i)
        began = time.perf_counter()
        traj = rollout(pd_policy(problem) if pd else policy, problem)
        wall = time.perf_counter() - began
        report = verify(problem, traj)
        rows.append(
            {
                "index": i,
                "circles": len(problem.circles),
                "outcome": traj.extra["outcome"],
                "env_ok": traj.status == "ok",
                "feasible": is_feasible(report, traj),
                "t_f": traj.t_f if is_feasible(report, traj) else None,
                "steps": len(traj.tau),
                "inference_s": traj.extra["inference_time_per_step_s"],
                "rollout_s": wall,
                "final_q_error": report.goal_q_error,
                "final_qd_error": report.goal_qd_error,
                "exact_feasible": exact[i]["feasible"],
                "exact_t_f": exact[i]["t_f"],
            }
        )
    both = [r for r in rows if r["feasible"] and r["exact_feasible"]]
    ratios = [r["t_f"] / r["exact_t_f"] for r in both]
    inference = np.array([r["inference_s"] for r in rows])
    summary = {
        "model": "pd" if pd else policy.source,
        "distribution": dist.name,
        "seed": args.seed,
        "n": args.n,
        "exact_starts": args.starts,
        "rl_success_rate_verified": float(np.mean([r["feasible"] for r in rows])),
        "rl_env_success_rate": float(np.mean([r["env_ok"] for r in rows])),
        "exact_success_rate_verified": float(np.mean([r["exact_feasible"] for r in rows])),
        "rl_success_on_exact_feasible": (
            float(np.mean([r["feasible"] for r in rows if r["exact_feasible"]]))
            if any(r["exact_feasible"] for r in rows)
            else None
        ),
        "both_solved": len(both),
        "median_t_f_ratio_rl_over_exact": float(np.median(ratios)) if ratios else None,
        "inference_time_per_step_ms_median": float(np.median(inference) * 1e3),
        "inference_time_per_step_ms_p95": float(np.percentile(inference, 95) * 1e3),
        "rollout_time_ms_median": float(np.median([r["rollout_s"] for r in rows]) * 1e3),
        "exact_solve_time_s_median": float(
            np.median([exact[i]["solve_time_s"] for i in range(args.n)])
        ),
        "outcomes": {
            k: sum(r["outcome"] == k for r in rows) for k in sorted({r["outcome"] for r in rows})
        },
        "median_final_q_error_rad": float(np.median([r["final_q_error"] for r in rows])),
        "median_final_qd_error_rad_s": float(np.median([r["final_qd_error"] for r in rows])),
    }
    print(dumps(summary, indent=2))
    if args.out:
        write_json(args.out, {**summary, "tasks": rows})


if __name__ == "__main__":
    main()
