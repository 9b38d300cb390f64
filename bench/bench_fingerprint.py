"""A behaviour fingerprint: statuses, methods and t_f of the exact solver and every planner mode
on seeded hera-reach tasks, to show that a refactor changes no number.

Run it on two checkouts and compare the files (equal means the same statuses, methods and
bit-identical t_f):

    python bench/bench_fingerprint.py --n 40 --seed 3 --out before.json   # on the old commit
    python bench/bench_fingerprint.py --n 40 --seed 3 --out after.json    # on the new commit
    python bench/bench_fingerprint.py --compare before.json after.json
"""

from __future__ import annotations

import argparse
import sys

from armtraj.datagen.distributions import get_distribution
from armtraj.io import read_json, write_json
from armtraj.ocp.exact import solve
from armtraj.planner.pipeline import MODES, Planner


def fingerprint(n: int, seed: int) -> list[dict]:
    """One row per task: [status, t_f] of 1- and 2-start exact solves, [status, method, t_f]
    of each planner mode (the shipped model)."""
    planner = Planner(None)
    rows = []
    for i, p in enumerate(get_distribution("hera-reach").samples(seed, n)):
        row: dict = {"i": i}
        for starts in (1, 2):
            e = solve(p, starts=starts)
            row[f"exact{starts}"] = [e.status, e.t_f if len(e.t) else None]
        for mode in MODES:
            t = planner.plan(p, mode)
            row[mode] = [t.status, t.method, t.t_f if len(t.t) else None]
        rows.append(row)
        print(f"{i + 1}/{n}", file=sys.stderr, flush=True)
    return rows


def compare(a: list[dict], b: list[dict]) -> int:
    """Print every difference; returns their count."""
    diffs = 0
    for x, y in zip(a, b, strict=True):
        for key in x:
            if x[key] != y.get(key):
                diffs += 1
                print(f"task {x['i']} {key}: {x[key]} -> {y.get(key)}")
    print(f"{len(a)} tasks compared, {diffs} differences")
    return diffs


def main() -> None:
    """Write a fingerprint, or compare two."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out", help="fingerprint JSON to write")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), help="two fingerprints")
    args = ap.parse_args()
    if args.compare:
        sys.exit(1 if compare(*(read_json(f) for f in args.compare)) else 0)
    if not args.out:
        ap.error("--out or --compare is required")
    write_json(args.out, fingerprint(args.n, args.seed))


if __name__ == "__main__":
    main()
