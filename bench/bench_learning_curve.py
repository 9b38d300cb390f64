"""The learning curve: the network trained on the first 1k, 3k, ... tasks of one dataset.

Each point trains a model on the training records of the first ``--tasks`` tasks
(``max_tasks``; the same validation split for all), into ``--out``/tasks-N (resumed where a
run stopped; a dataset that grew since needs a new ``--out``), then plans the validation
split's solved records with it as `bench_heads.py` does (project mode, no fallback, the
reference verifier). Training overrides follow the sizes, as for `armtraj train`:

    python bench/bench_learning_curve.py --data data/hera-reach-10k --tasks 1000 3000 10000 \
        --out runs/curve -- heads=3 epochs=250 patience=60 tf_weight=100 weight_decay=1e-4
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench_heads import COLUMNS, plan_split, split_records

from armtraj.datagen.dataset import load_arrays
from armtraj.train.loop import TrainConfig, train


def main() -> None:
    """Train one model per size and print the curve as a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--tasks", type=int, nargs="+", required=True, help="tasks per point")
    ap.add_argument("--out", required=True, help="folder of the runs, one per point")
    ap.add_argument("--mode", default="project", choices=("project", "refine"))
    ap.add_argument("--limit", type=int, default=None, help="at most this many val records")
    ap.add_argument("overrides", nargs="*", help="training key=value, as for armtraj train")
    args = ap.parse_args()

    records = split_records(args.data, "val", args.limit)
    print(f"{args.data} val: {len(records)} solved records, mode {args.mode}")
    rows = []
    for tasks in args.tasks:
        cfg = TrainConfig.from_overrides({"data": args.data, "max_tasks": tasks}, args.overrides)
        run = Path(args.out) / f"tasks-{tasks}"
        train(cfg, run, command=f"bench_learning_curve.py point max_tasks={tasks}", progress=False)
        meta = json.loads((run / "checkpoint" / "model.json").read_text())
        if meta["n_val"] != len(load_arrays(args.data, "val")["t_f"]):
            raise SystemExit(f"{run}: trained while the dataset was smaller; use a new --out")
        result = plan_split(str(run), records, args.mode)
        rows.append(
            f"| {tasks} | {meta['n_train']} | {meta['epoch']} | {meta['val_loss']:.3f} | "
            f"{100 * meta['val_tf_rel_err_median']:.2f} | {result.cells()} |"
        )
        print(rows[-1], flush=True)
    print(f"\n| tasks | train records | best epoch | val loss | val t_f error % | {COLUMNS} |")
    print("|---" * (5 + COLUMNS.count("|") + 1) + "|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
