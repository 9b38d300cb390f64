"""The dataset generation job: solve every task of a config into a store, resumably.

Rerunning a job into its directory first checks every shard already there (hashes, index),
drops damaged ones, and solves only what is missing, in index order; records are pure
functions of (config, index), so the result equals an uninterrupted run record for record.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from armtraj.datagen import backends, store
from armtraj.datagen.records import JobConfig, digest, load_task_solver
from armtraj.io import jsonable


@dataclass(frozen=True)
class RunOptions:
    """How a job runs; none of it changes the records."""

    workers: int = 1  #: worker processes (local) or CPUs of a local Ray (ray)
    backend: str = "local"  #: "local" (process pool) or "ray"
    address: str | None = None  #: address of a running Ray cluster; None starts a local one
    progress: str = "auto"  #: "bar" (tqdm), "log" (a line per shard), "none", "auto" (bar on a TTY)
    #: the workers' solver factory, ``package.module:name`` (`records.load_task_solver`); None
    #: is `records.TaskSolver`. It must give TaskSolver's records (the tests inject faults)
    task_solver: str | None = None

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers: must be at least 1, got {self.workers}")
        if self.backend not in ("local", "ray"):
            raise ValueError(f"backend: 'local' or 'ray', got {self.backend!r}")
        if self.address and self.backend != "ray":
            raise ValueError("address: only with backend 'ray'")
        if self.progress not in ("auto", "bar", "log", "none"):
            raise ValueError(f"progress: auto, bar, log or none, got {self.progress!r}")
        load_task_solver(self.task_solver)  # a bad name fails here, not in every worker


class _Progress:
    """A tqdm bar on a terminal, else one log line per committed shard."""

    def __init__(self, mode: str, job: JobConfig, done: int, todo: int):
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.mode, self.job, self.todo, self.done0 = mode, job, todo, done
        self.began = time.monotonic()
        self.solved = 0
        self.bar = None
        if mode == "bar":
            self.bar = tqdm(total=job.n, initial=done, unit="task", desc="datagen", smoothing=0.05)

    def task(self) -> None:
        """One more task finished."""
        self.solved += 1
        if self.bar is not None:
            self.bar.update(1)

    def shard(self, shard: int, entry: dict, committed: int) -> None:
        """A shard was committed: its log line (log mode)."""
        if self.mode != "log":
            return
        elapsed = time.monotonic() - self.began
        rate = self.solved / elapsed if elapsed > 0 else 0.0
        left = self.todo - self.solved
        eta = f"{left / rate / 60:.1f} min" if rate > 0 else "?"
        counts = " ".join(f"{k} {v}" for k, v in entry["counts"].items())
        print(
            f"datagen: shard {store.shard_name(shard)} committed ({entry['count']} records: "
            f"{counts}); shards {committed}/{self.job.n_shards}, {rate:.2f} tasks/s, ETA {eta}",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        """Close the bar, if any."""
        if self.bar is not None:
            self.bar.close()


def scan(root: Path, job: JobConfig, meta: dict, *, log: bool = True) -> dict[str, dict]:
    """The valid shards already in the store (repairing the index); damaged ones removed."""
    store.remove_stale_temporaries(root)
    valid: dict[str, dict] = {}
    for shard in range(job.n_shards):
        name = store.shard_name(shard)
        path = store.shard_path(root, shard)
        if not path.exists():
            continue
        entry = meta["index"].get(name)
        problem = store.check_shard(root, job, shard, entry)
        if problem:
            if log:
                print(f"datagen: shard {name}: {problem}; solving it again", file=sys.stderr)
            shutil.rmtree(path)
            continue
        if entry is None:  # committed, but the writer died before the index was updated
            attrs = store.shard_attrs(root, shard)
            entry = {k: attrs[k] for k in ("first", "count", "digest", "counts")}
        valid[name] = entry
    return valid


def run_job(
    root: str | Path,
    job: JobConfig,
    options: RunOptions | None = None,
    *,
    on_record: Callable[[dict], None] | None = None,
) -> dict:
    """Generate (or finish) the dataset of ``job`` in ``root``; returns ``summary(root)``.

    ``on_record`` is called with every finished record (completion order), e.g. for timing.
    """
    options = options or RunOptions()
    root = Path(root)
    meta = store.open_for_job(root, job)
    with store.lock(root):
        return _run_locked(root, job, meta, options, on_record)


def _run_locked(
    root: Path,
    job: JobConfig,
    meta: dict,
    options: RunOptions,
    on_record: Callable[[dict], None] | None,
) -> dict:
    index = scan(root, job, meta)
    meta["index"] = index
    meta["complete"] = False
    store.write_meta(root, meta)

    missing = [s for s in range(job.n_shards) if store.shard_name(s) not in index]
    indices = [i for s in missing for i in job.shard_range(s)]
    progress = _Progress(options.progress, job, job.n - len(indices), len(indices))
    pending: dict[int, list[dict]] = {}
    open_limit = options.workers + 2  # shards held in memory at once: bounded, not O(N)
    order = list(missing)

    def may_submit(i: int) -> bool:
        return i // job.shard_size in order[:open_limit]

    try:
        for record in _records(job, indices, options, may_submit):
            progress.task()
            if on_record is not None:
                on_record(record)
            shard = record["index"] // job.shard_size
            pending.setdefault(shard, []).append(record)
            if len(pending[shard]) == len(job.shard_range(shard)):
                entry = store.write_shard(root, job, shard, pending.pop(shard))
                index[store.shard_name(shard)] = entry
                order.remove(shard)
                meta["index"] = dict(sorted(index.items()))
                store.write_meta(root, meta)
                progress.shard(shard, entry, len(index))
    finally:
        progress.close()
    meta["counts"] = _total_counts(index)
    meta["complete"] = len(index) == job.n_shards
    store.write_meta(root, meta)
    return summary(root)


def _records(
    job: JobConfig, indices: list[int], options: RunOptions, may_submit: Any
) -> Iterator[dict]:
    if not indices:
        return iter(())
    if options.backend == "ray":
        return backends.run_ray(
            job, indices, options.workers, may_submit, options.address, options.task_solver
        )
    return backends.run_local(job, indices, options.workers, may_submit, options.task_solver)


def _total_counts(index: dict[str, dict]) -> dict[str, int]:
    total: dict[str, int] = {}
    for entry in index.values():
        for k, v in entry["counts"].items():
            total[k] = total.get(k, 0) + v
    return total


def summary(root: str | Path) -> dict[str, Any]:
    """Counts by status, verified-feasible count, t_f statistics and the digest.

    The digest is recomputed from the stored content (every record's hash is checked), so
    it is equal for equal datasets and never just echoes the index. Missing or damaged shards
    are listed and left out of the statistics.
    """
    meta = store.read_meta(root)
    job = JobConfig.from_dict(meta["config"])
    hashes: list[str] = []
    statuses, feasible, t_f, wall, n_modes = [], [], [], [], []
    with_modes = meta["schema"] != "armtraj.dataset/1"
    problems: dict[str, str] = {}
    for shard in range(job.n_shards):
        name = store.shard_name(shard)
        what = store.check_shard(root, job, shard, meta.get("index", {}).get(name))
        if what:
            problems[name] = what
            continue
        data = store.read_shard(root, shard, ("hash", "status", "feasible", "t_f", "wall_time_s"))
        hashes.extend(str(h) for h in data["hash"])
        if with_modes:
            n_modes.append(store.read_shard(root, shard, ("n_modes",))["n_modes"])
        else:  # armtraj.dataset/1: a solved record's solution is its one mode
            n_modes.append(((data["status"] == 0) & data["feasible"].astype(bool)).astype(int))
        statuses.append(data["status"])
        feasible.append(data["feasible"])
        t_f.append(data["t_f"])
        wall.append(data["wall_time_s"])
    cat = (lambda xs: np.concatenate(xs)) if statuses else (lambda xs: np.zeros(0))
    status, ok_feasible, tf, wall_s = cat(statuses), cat(feasible), cat(t_f), cat(wall)
    modes = cat(n_modes)
    good = (status == 0) & ok_feasible.astype(bool)
    counts = {name: int(np.sum(status == code)) for name, code in store.STATUS_CODES.items()}
    stats = None
    if good.any():
        v = tf[good]
        stats = {
            "min": float(v.min()),
            "median": float(np.median(v)),
            "mean": float(v.mean()),
            "max": float(v.max()),
        }
    return {
        "path": str(root),
        "n": job.n,
        "records": int(len(status)),
        "complete": not problems and len(status) == job.n,
        "counts": counts,
        "verified_feasible": int(good.sum()),
        "modes": {
            "1": int(np.sum(modes == 1)),
            "2": int(np.sum(modes == 2)),
            "3+": int(np.sum(modes >= 3)),
        },
        "t_f": stats,
        "wall_time_s": {"total": float(wall_s.sum()), "mean": float(wall_s.mean())}
        if len(wall_s)
        else None,
        "digest": digest(hashes) if not problems and len(status) == job.n else None,
        "partial_digest": digest(hashes),
        "problems": problems,
        "schema": meta["schema"],
        "config": jsonable(meta["config"]),
        "versions": meta.get("versions", {}),
    }
