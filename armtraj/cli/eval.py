"""`armtraj eval`: every method on the same tasks, verified, timed, reported."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from armtraj.cli.common import EXIT_INFEASIBLE, EXIT_OK
from armtraj.errors import InputError
from armtraj.eval.methods import MethodOptions, check_available, parse_methods
from armtraj.eval.report import summary_markdown, write_report
from armtraj.eval.results import RESULTS
from armtraj.eval.runner import EvalConfig, run_eval

_EPILOG = """\
examples:
  armtraj eval --distribution hera-reach --n 200 --seed 0 \\
      --methods exact,exact-multistart,refine,raw --out runs/eval-reach
  armtraj eval --problems my_tasks/ --methods exact,mine=mypkg.planners:make --out runs/mine
  armtraj eval --report-only --out runs/eval-reach

Running the same command again resumes: finished (task, method) pairs are not redone.
Exit code 0 when every pair ran, 1 when some call crashed or a method could not start.
"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `eval` to the subcommands."""
    p = sub.add_parser(
        "eval",
        help="compare methods against the exact OCP: results, plots, report",
        description="Run methods on the same tasks, verify every trajectory, write "
        "results.jsonl, trajectories/, problems/, summary.json, report.md and report.html.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--problems", metavar="DIR", help="folder of problem files (task = stem)")
    src.add_argument("--distribution", metavar="D", help="distribution name or file")
    p.add_argument("--n", type=int, default=None, help="number of distribution tasks")
    p.add_argument("--seed", type=int, default=None, help="distribution seed")
    p.add_argument(
        "--methods",
        default="exact,exact-multistart",
        help="comma-separated: exact, exact-multistart, raw, project, refine, rl, "
        "or NAME=package.module:factory (default: exact,exact-multistart)",
    )
    p.add_argument("--model", metavar="RUN", help="planner checkpoint (default: shipped model)")
    p.add_argument(
        "--rl-model",
        metavar="RUN",
        help="RL baseline run folder for rl (default: the shipped policy)",
    )
    p.add_argument("--starts", type=int, default=8, help="starts of exact-multistart (default 8)")
    p.add_argument(
        "--no-paper-cases",
        action="store_true",
        help="do not run the paper's cases 1-4 (Table 2 section)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="only re-render the report of an existing --out folder",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (resumed if it exists)"
    )
    p.set_defaults(handler=_eval)


def _eval(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if args.report_only:
        if not (out / RESULTS).exists():
            raise InputError(f"--report-only: {out} holds no results.jsonl")
        print(summary_markdown(write_report(out)))
        return EXIT_OK

    if args.problems is None and args.distribution is None:
        raise InputError("give --problems DIR or --distribution D --n N --seed S")
    if args.distribution is not None:
        if args.n is None or args.seed is None:
            raise InputError("--distribution needs --n N and --seed S (seeds are always explicit)")
        if args.n < 1:
            raise InputError(f"--n: must be at least 1, got {args.n}")
        if args.seed < 0:
            raise InputError(f"--seed: must not be negative, got {args.seed}")
    elif args.n is not None or args.seed is not None:
        raise InputError("--n and --seed go with --distribution, not --problems")
    if args.starts < 1:
        raise InputError(f"--starts: must be at least 1, got {args.starts}")
    try:
        methods = parse_methods(args.methods)
    except ValueError as err:
        raise InputError(str(err)) from None
    if any(":" in m.target for m in methods) and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # custom method modules resolve as under `python -m`

    config = EvalConfig(
        out=out,
        methods=tuple(methods),
        options=MethodOptions(starts=args.starts, model=args.model, rl_model=args.rl_model),
        problems_dir=None if args.problems is None else Path(args.problems),
        distribution=args.distribution,
        n=args.n or 0,
        seed=args.seed or 0,
        paper_cases=not args.no_paper_cases,
        command=shlex.join(["armtraj", *sys.argv[1:]])
        if sys.argv[1:2] == ["eval"]
        else shlex.join(["armtraj", "eval", *_argv_of(args)]),
    )
    for spec in methods:  # before anything runs: a missing model is bad input, not a crash
        try:
            check_available(spec, config.options)
        except ValueError as err:
            raise InputError(str(err)) from None
    outcome = run_eval(config)
    print(summary_markdown(outcome["summary"]))
    print(f"report: {out / 'report.html'}", file=sys.stderr)
    crashes = sum(r.get("error") is not None for r in outcome["rows"])
    for name, why in outcome["not_run"].items():
        print(f"armtraj eval: method {name} did not run: {why}", file=sys.stderr)
    if crashes:
        print(f"armtraj eval: {crashes} pairs crashed (recorded in results.jsonl)", file=sys.stderr)
    return EXIT_INFEASIBLE if crashes or outcome["not_run"] else EXIT_OK


def _argv_of(args: argparse.Namespace) -> list[str]:
    """The options as a command line, when the handler was not started from the shell."""
    argv = []
    for key in (
        "problems",
        "distribution",
        "n",
        "seed",
        "methods",
        "model",
        "rl_model",
        "starts",
        "out",
    ):
        value = getattr(args, key)
        if value is not None:
            argv += [f"--{key.replace('_', '-')}", str(value)]
    if args.no_paper_cases:
        argv.append("--no-paper-cases")
    return argv
