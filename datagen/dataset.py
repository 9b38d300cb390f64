"""Reading a dataset: deterministic splits, the index of a selection, numpy arrays, records.

Nothing here loads the whole store: the index (a few small arrays per shard) is read once and
records are read shard by shard. The PyTorch ``Dataset`` over the same selection is
`armtraj.datagen.torch_dataset.TrajectoryDataset` (this module does not import PyTorch).

Example::

    from armtraj.datagen import TrajectoryDataset, load_arrays

    train = TrajectoryDataset("data/hera-reach-4k", split="train")   # solved records only
    item = train[0]            # dict of torch tensors: start, goal, circles, circle_mask, ...
    arrays = load_arrays("data/hera-reach-4k", "val")                # dict of numpy arrays
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from armtraj.datagen import store
from armtraj.datagen.records import STATUS_CODES, JobConfig
from armtraj.problem import Problem
from armtraj.trajectory import SCHEMA as TRAJECTORY_SCHEMA
from armtraj.trajectory import Trajectory

#: Split names (`split_of`).
SPLITS = ("train", "val", "test")
#: Fields of every item and of ``load_arrays``; circles are NaN-padded to the distribution's
#: maximum count, ``circle_mask`` marks the real ones.
FIELDS = (
    "index",
    "start",
    "goal",
    "circles",
    "circle_mask",
    "t_f",
    "t",
    "q",
    "qd",
    "tau",
    "status",
    "feasible",
)
#: The stored arrays the fields come from (``n_circles`` gives ``circle_mask``).
STORED = (
    "index",
    "start",
    "goal",
    "circles",
    "n_circles",
    "t_f",
    "t",
    "q",
    "qd",
    "tau",
    "status",
    "feasible",
)


@dataclass(frozen=True)
class SplitConfig:
    """Fractions of a split by a hash of the record index: stable as the dataset grows."""

    train: float = 0.8  #: fraction of records in the training split
    val: float = 0.1  #: fraction in validation; the rest is test
    salt: str = "armtraj-split/1"  #: changes the assignment as a whole when changed

    def __post_init__(self) -> None:
        if not (self.train >= 0 and self.val >= 0 and self.train + self.val <= 1):
            raise ValueError(f"SplitConfig: need 0 <= train, val and train + val <= 1, got {self}")


def split_of(index: int, config: SplitConfig | None = None) -> str:
    """The split ('train', 'val' or 'test') of record ``index``; a pure function of the index."""
    config = config or SplitConfig()
    h = hashlib.sha256(f"{config.salt}:{int(index)}".encode()).digest()
    u = int.from_bytes(h[:8], "little") / 2.0**64
    if u < config.train:
        return "train"
    return "val" if u < config.train + config.val else "test"


def _check_split(split: str | None) -> None:
    if split is not None and split not in SPLITS:
        raise ValueError(f"split: one of {SPLITS} or None, got {split!r}")


class DatasetIndex:
    """Which records (shard, row) belong to a selection; reads only the index arrays."""

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        *,
        solved_only: bool = True,
        splits: SplitConfig | None = None,
    ):
        _check_split(split)
        self.root = Path(root)
        meta = store.read_meta(self.root)
        self.job = JobConfig.from_dict(meta["config"])
        rows: list[tuple[int, int]] = []
        for shard in store.committed_shards(self.root):
            data = store.read_shard(self.root, shard, ("index", "status", "feasible"))
            for row, (i, status, feasible) in enumerate(
                zip(data["index"], data["status"], data["feasible"], strict=True)
            ):
                if solved_only and not (status == STATUS_CODES["ok"] and feasible):
                    continue
                if split is not None and split_of(int(i), splits) != split:
                    continue
                rows.append((shard, row))
        self.rows = rows

    def __len__(self) -> int:
        """Number of selected records."""
        return len(self.rows)


def load_arrays(
    root: str | Path,
    split: str | None = "train",
    *,
    solved_only: bool = True,
    splits: SplitConfig | None = None,
) -> dict[str, np.ndarray]:
    """Stacked numpy arrays (``FIELDS``) of one split, read shard by shard.

    Memory is that of the result only. With ``solved_only`` (default) only records with
    status ``ok`` that the verifier passed are returned.
    """
    root = Path(root)
    selection = DatasetIndex(root, split, solved_only=solved_only, splits=splits)
    job = selection.job
    cols: dict[str, list[np.ndarray]] = {name: [] for name in FIELDS}
    by_shard: dict[int, list[int]] = {}
    for shard, row in selection.rows:
        by_shard.setdefault(shard, []).append(row)
    for shard, rows in by_shard.items():
        arrays = store.read_shard(root, shard, STORED)
        idx = np.asarray(rows)
        k = arrays["n_circles"][idx]
        cols["circle_mask"].append(np.arange(arrays["circles"].shape[1])[None, :] < k[:, None])
        for name in STORED:
            if name != "n_circles":
                cols[name].append(arrays[name][idx])
    n, c, big_n = job.n_joints, job.max_circles, job.intervals
    empty = {
        "index": np.zeros(0, np.int64),
        "start": np.zeros((0, n)),
        "goal": np.zeros((0, n)),
        "circles": np.zeros((0, c, 3)),
        "circle_mask": np.zeros((0, c), bool),
        "t_f": np.zeros(0),
        "t": np.zeros((0, big_n + 1)),
        "q": np.zeros((0, big_n + 1, n)),
        "qd": np.zeros((0, big_n + 1, n)),
        "tau": np.zeros((0, big_n, n)),
        "status": np.zeros(0, np.int8),
        "feasible": np.zeros(0, bool),
    }
    return {name: np.concatenate(parts) if parts else empty[name] for name, parts in cols.items()}


def load_record(
    root: str | Path, index: int
) -> tuple[Problem | None, Trajectory | None, dict[str, Any]]:
    """Record ``index`` as ``(Problem, Trajectory or None, info)`` for plots and evaluation."""
    root = Path(root)
    job = JobConfig.from_dict(store.read_meta(root)["config"])
    if not 0 <= index < job.n:
        raise IndexError(f"index {index}: the dataset has {job.n} tasks")
    shard, row = divmod(index, job.shard_size)
    data = store.read_shard(root, shard, ("info", "has_traj", "t", "q", "qd", "tau"))
    info = json.loads(str(data["info"][row]))
    problem = Problem.from_dict(info["task"]) if info["task"] else None
    traj = None
    if bool(data["has_traj"][row]):
        traj = Trajectory.from_dict(  # the record as a trajectory file would hold it
            {
                "schema": TRAJECTORY_SCHEMA,
                **{k: data[k][row] for k in ("t", "q", "qd", "tau")},
                "status": info["status"],
                "method": "exact",
                "iterations": info["iterations"],
                "message": info["message"],
            }
        )
    return problem, traj, info
