"""Subcommands `armtraj datagen` and `armtraj dataset info|check|plot`."""

from __future__ import annotations

import argparse
import sys

from armtraj.cli.common import EXIT_INFEASIBLE, EXIT_OK, print_json
from armtraj.datagen.distributions import get_distribution
from armtraj.datagen.job import RunOptions, run_job, summary
from armtraj.datagen.plots import plot_dataset
from armtraj.datagen.records import JobConfig
from armtraj.datagen.store import check_store
from armtraj.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    """Add `datagen` and `dataset` to the subcommands."""
    p = sub.add_parser(
        "datagen",
        help="solve random tasks with the exact OCP into a dataset (resumable)",
        description="Solve tasks 0..N-1 of a distribution into a chunked zarr store. Rerun the "
        "same command to resume or repair; a directory made with other settings is refused.",
    )
    p.add_argument(
        "--distribution",
        default="hera-reach",
        help="built-in name (hera-reach, hera-anystart) or a YAML/JSON file",
    )
    p.add_argument("--n", type=int, required=True, help="number of tasks")
    p.add_argument("--seed", type=int, required=True, help="task seed")
    p.add_argument("--out", required=True, help="dataset directory")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--starts", type=int, default=1, help="multi-start count (default 1)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    p.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        help="solver CPU seconds per start; the worker is stopped at starts x this "
        "+ 30 s (default 60)",
    )
    p.add_argument("--shard-size", type=int, default=64, help="records per shard (default 64)")
    p.add_argument("--progress", choices=("auto", "bar", "log", "none"), default="auto")
    p.add_argument(
        "--task-solver",
        metavar="MODULE:NAME",
        help="the workers' solver factory, called with the job config (default: armtraj's "
        "TaskSolver); it must give the same records, e.g. a wrapper for instrumentation",
    )
    p.set_defaults(handler=_datagen)

    p = sub.add_parser("dataset", help="inspect a dataset: info, check, plot")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    q = dsub.add_parser("info", help="counts by status, t_f statistics and the digest")
    q.add_argument("dir")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(handler=_info)
    q = dsub.add_parser("check", help="find missing, truncated or corrupted shards")
    q.add_argument("dir")
    q.set_defaults(handler=_check)
    q = dsub.add_parser("plot", help="goals, circles, t_f histogram and sample trajectories")
    q.add_argument("dir")
    q.add_argument("-o", "--out", required=True, help="PNG to write")
    q.add_argument("--examples", type=int, default=4, help="trajectories to draw (default 4)")
    q.set_defaults(handler=_plot)


def _datagen(args: argparse.Namespace) -> int:
    dist = get_distribution(args.distribution)
    try:
        job = JobConfig.create(
            dist.to_dict(), args.seed, args.n, args.starts, args.time_limit, args.shard_size
        )
        options = RunOptions(
            args.workers, args.backend, args.address, args.progress, args.task_solver
        )
    except ValueError as err:
        raise InputError(str(err)) from None
    result = run_job(args.out, job, options)  # a StoreError is an InputError: exit 2
    print_json(_short(result))
    return EXIT_OK if result["complete"] else EXIT_INFEASIBLE


def _short(result: dict) -> dict:
    keys = (
        "path",
        "n",
        "records",
        "complete",
        "counts",
        "verified_feasible",
        "modes",
        "t_f",
        "digest",
        "problems",
    )
    return {k: result[k] for k in keys}


def _grouped(problems: dict[str, str]) -> list[tuple[str, str]]:
    """(names, what) with runs of consecutive missing shards folded into one range."""
    out: list[tuple[str, str]] = []
    run: list[str] = []

    def flush() -> None:
        if run:
            out.append((run[0] if len(run) == 1 else f"{run[0]}-{run[-1]} ({len(run)})", "missing"))
            run.clear()

    for name, what in problems.items():
        if what == "missing" and (not run or int(name[1:]) == int(run[-1][1:]) + 1):
            run.append(name)
            continue
        flush()
        if what == "missing":
            run.append(name)
        else:
            out.append((name, what))
    flush()
    return out


def _info(args: argparse.Namespace) -> int:
    result = summary(args.dir)
    if args.json:
        print_json(result, indent=2)
        return EXIT_OK
    dist = result["config"]["distribution"].get("name", "?")
    print(
        f"dataset {result['path']}: {result['records']}/{result['n']} records "
        f"({dist}, seed {result['config']['seed']}, starts {result['config']['starts']})"
    )
    print(
        "  status: "
        + ", ".join(f"{k} {v}" for k, v in result["counts"].items())
        + f"; verified feasible {result['verified_feasible']}"
    )
    modes = result["modes"]
    print(f"  modes: {modes['1']} records with 1, {modes['2']} with 2, {modes['3+']} with 3+")
    if result["t_f"]:
        s = result["t_f"]
        print(
            f"  t_f (s): min {s['min']:.4f}, median {s['median']:.4f}, "
            f"mean {s['mean']:.4f}, max {s['max']:.4f}"
        )
    print(f"  digest: {result['digest'] or '(incomplete) ' + result['partial_digest']}")
    for name, what in _grouped(result["problems"]):
        print(f"  shard {name}: {what}")
    return EXIT_OK


def _check(args: argparse.Namespace) -> int:
    report = check_store(args.dir)
    for name, what in _grouped(report["problems"]):
        print(f"{args.dir}: shard {name}: {what}")
    for name in report["stale"]:
        print(f"{args.dir}: {name}: stale temporary (removed by the next datagen run)")
    if report["problems"]:
        print(
            f"{args.dir}: {len(report['problems'])} of {report['expected']} shards bad; "
            "rerun the datagen command to repair",
            file=sys.stderr,
        )
        return EXIT_INFEASIBLE
    print(f"{args.dir}: all {report['expected']} shards ok")
    return EXIT_OK


def _plot(args: argparse.Namespace) -> int:
    plot_dataset(args.dir, args.out, examples=args.examples)
    print(args.out)
    return EXIT_OK
