"""`armtraj rl train` and `armtraj rl eval`: stable-baselines3 baselines on `ArmReach-v0`."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from armtraj.check.feasible import is_feasible, verified
from armtraj.cli.common import EXIT_INFEASIBLE, EXIT_OK, print_json
from armtraj.datagen.distributions import get_distribution
from armtraj.envs.baselines import (
    ladder_summary,
    load_policy,
    pd_policy,
    resolve_config,
    rollout,
    train,
)
from armtraj.errors import InputError
from armtraj.io import write_json
from armtraj.ocp.exact import solve
from armtraj.problem import Problem


def register(sub: argparse._SubParsersAction) -> None:
    """Add `rl train` and `rl eval` to the subcommands."""
    rl = sub.add_parser("rl", help="reinforcement-learning baselines (stable-baselines3)")
    rl_sub = rl.add_subparsers(dest="rl_command", metavar="RL_COMMAND", required=True)

    p = rl_sub.add_parser("train", help="train an SB3 agent on armtraj/ArmReach-v0")
    p.add_argument("--algo", required=True, choices=("sac", "td3", "ppo"))
    p.add_argument("--steps", required=True, type=int, help="environment steps")
    p.add_argument("--out", required=True, help="run folder to write")
    p.add_argument("--distribution", default="hera-reach", help="built-in name or file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", help="YAML merged over the packaged rl.yaml")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one setting (YAML value), e.g. train.max_minutes=25",
    )
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    p.set_defaults(handler=_train)

    p = rl_sub.add_parser("eval", help="roll a trained policy out on tasks; writes trajectories")
    p.add_argument(
        "--model",
        required=True,
        help="run folder (or a model zip inside one), `shipped` for the policy shipped in the "
        "package, or `pd` for the hand-written PD law",
    )
    p.add_argument(
        "--problems",
        required=True,
        help="folder of armtraj.problem/1 files, or a distribution name or file",
    )
    p.add_argument("--n", type=int, default=100, help="tasks drawn from a distribution")
    p.add_argument("--seed", type=int, default=20_240_601, help="distribution seed of the tasks")
    p.add_argument("--out", required=True, help="folder for trajectories and summary.json")
    p.add_argument(
        "--exact-starts",
        type=int,
        default=2,
        help="multi-start count of the exact optimum each rollout is compared with (0: none)",
    )
    p.set_defaults(handler=_eval)


def _train(args: argparse.Namespace) -> int:
    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    get_distribution(args.distribution)  # bad names fail before torch and SB3 load
    config = resolve_config(args.config, args.set)
    command = shlex.join(["armtraj", *sys.argv[1:]])
    summary = train(
        args.algo,
        args.steps,
        args.out,
        distribution=args.distribution,
        seed=args.seed,
        config=config,
        resume=args.resume,
        command=command,
    )
    print_json(summary)
    return EXIT_OK


def _load_tasks(spec: str, n: int, seed: int) -> list[tuple[str, Problem]]:
    path = Path(spec)
    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise InputError(f"--problems: no *.json problem files in {path}")
        return [(f.stem, Problem.load(f)) for f in files]
    if n < 1:
        raise InputError(f"--n: must be at least 1, got {n}")
    dist = get_distribution(spec)
    return [(f"task_{i:04d}", dist.sample(seed, i)) for i in range(n)]


def _exact_t_f(problem: Problem, starts: int) -> float | None:
    """The exact optimum's t_f if the solver finds one the verifier passes, else None."""
    traj, report = verified(problem, solve(problem, starts=starts))
    return traj.t_f if is_feasible(report, traj) else None


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def _eval(args: argparse.Namespace) -> int:
    if args.exact_starts < 0:
        raise InputError(f"--exact-starts: must be 0 (none) or more, got {args.exact_starts}")
    pd = args.model == "pd"
    policy = None if pd else load_policy(args.model)
    tasks = _load_tasks(args.problems, args.n, args.seed)
    out = Path(args.out)
    rows = []
    for name, problem in tqdm(tasks, unit="task", mininterval=5.0):
        traj = rollout(pd_policy(problem) if pd else policy, problem)
        traj, report = verified(problem, traj)
        traj.save(out / f"{name}.json")
        if not Path(args.problems).is_dir():  # drawn here: write them beside their rollouts
            (out / "problems").mkdir(parents=True, exist_ok=True)
            problem.save(out / "problems" / f"{name}.json")
        exact = _exact_t_f(problem, args.exact_starts) if args.exact_starts else None
        rows.append(
            {
                "task": name,
                "status": traj.status,
                "outcome": traj.extra["outcome"],
                "feasible": is_feasible(report, traj),
                "t_f": traj.t_f,
                "exact_t_f": exact,
                "ladder_t": dict(traj.extra["ladder_t"]),
                "inference_time_per_step_s": traj.extra["inference_time_per_step_s"],
                "reason": report.reason,
            }
        )
    feasible = [r for r in rows if r["feasible"]]
    solvable = [r for r in rows if r["exact_t_f"] is not None]
    summary = {
        "model": "pd" if pd else policy.source,
        "base_controller": "pd" if pd else policy.env.base,
        "problems": args.problems,
        "n": len(rows),
        "exact_starts": args.exact_starts,
        "n_solvable": len(solvable) if args.exact_starts else None,
        "env_success_rate": float(np.mean([r["status"] == "ok" for r in rows])),
        "verified_feasible_rate": len(feasible) / len(rows),
        "verified_feasible_rate_solvable": (
            sum(r["feasible"] for r in solvable) / len(solvable) if solvable else None
        ),
        "env_verifier_disagreements": sum((r["status"] == "ok") != r["feasible"] for r in rows),
        "median_t_f_feasible": _median([r["t_f"] for r in feasible]),
        "median_t_f_over_exact": _median(
            [r["t_f"] / r["exact_t_f"] for r in solvable if r["feasible"]]
        ),
        "ladder": ladder_summary([r["ladder_t"] for r in rows], [r["exact_t_f"] for r in rows]),
        "median_inference_time_per_step_s": float(
            np.median([r["inference_time_per_step_s"] for r in rows])
        ),
        "outcomes": {
            k: sum(r["outcome"] == k for r in rows) for k in sorted({r["outcome"] for r in rows})
        },
        "tasks": rows,
    }
    write_json(out / "summary.json", summary)
    print_json({k: v for k, v in summary.items() if k != "tasks"})
    return EXIT_OK if feasible else EXIT_INFEASIBLE
