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
from armtraj.datagen.records import MODE_ARRAYS, STATUS_CODES, JobConfig
from armtraj.ocp.homotopy import signature
from armtraj.problem import Problem, parse_arm
from armtraj.trajectory import SCHEMA as TRAJECTORY_SCHEMA
from armtraj.trajectory import Trajectory

#: Split names (`split_of`).
SPLITS = ("train", "val", "test")
#: Fields of ``load_arrays`` (and, but for the mode arrays, of every `TrajectoryDataset`
#: item); circles are NaN-padded to the distribution's maximum count, ``circle_mask`` marks
#: the real ones.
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
    *MODE_ARRAYS,
)
#: The stored arrays the fields come from (``n_circles`` gives ``circle_mask``; the mode
#: arrays, ``MODE_ARRAYS``, are read apart: an armtraj.dataset/1 shard has none).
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
    status ``ok`` that the verifier passed are returned. The modes, padded to M = ``starts``:
    ``n_modes`` (R,), ``mode_t_f`` (R, M) NaN-padded, ``mode_t`` (R, M, N+1), ``mode_q`` and
    ``mode_qd`` (R, M, N+1, n), ``mode_tau`` (R, M, N, n), ``mode_signature`` (R, M, C_max*n)
    int8 0-padded; mode 0 is the record's own solution. An armtraj.dataset/1 dataset reads
    with that solution as its only mode (``n_modes`` 1 when solved and verified, else 0) and
    its signature computed from it.
    """
    root = Path(root)
    selection = DatasetIndex(root, split, solved_only=solved_only, splits=splits)
    job = selection.job
    with_modes = store.read_meta(root)["schema"] != "armtraj.dataset/1"
    cols: dict[str, list[np.ndarray]] = {name: [] for name in FIELDS}
    by_shard: dict[int, list[int]] = {}
    for shard, row in selection.rows:
        by_shard.setdefault(shard, []).append(row)
    for shard, rows in by_shard.items():
        arrays = store.read_shard(root, shard, STORED + (MODE_ARRAYS if with_modes else ()))
        if not with_modes:
            arrays.update(_modes_of_v1(job, arrays))
        idx = np.asarray(rows)
        k = arrays["n_circles"][idx]
        cols["circle_mask"].append(np.arange(arrays["circles"].shape[1])[None, :] < k[:, None])
        for name in FIELDS:
            if name != "circle_mask":
                cols[name].append(arrays[name][idx])
    n, c, big_n, m = job.n_joints, job.max_circles, job.intervals, job.starts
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
        "n_modes": np.zeros(0, np.int16),
        "mode_t_f": np.zeros((0, m)),
        "mode_t": np.zeros((0, m, big_n + 1)),
        "mode_q": np.zeros((0, m, big_n + 1, n)),
        "mode_qd": np.zeros((0, m, big_n + 1, n)),
        "mode_tau": np.zeros((0, m, big_n, n)),
        "mode_signature": np.zeros((0, m, c * n), np.int8),
    }
    return {name: np.concatenate(parts) if parts else empty[name] for name, parts in cols.items()}


def _modes_of_v1(job: JobConfig, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The mode arrays of an armtraj.dataset/1 shard: its solution as mode 0, where solved."""
    s, m = len(arrays["index"]), job.starts
    n, c = job.n_joints, job.max_circles
    solved = (arrays["status"] == STATUS_CODES["ok"]) & arrays["feasible"].astype(bool)
    out = {
        "n_modes": solved.astype(np.int16),
        "mode_t_f": np.full((s, m), np.nan),
        "mode_signature": np.zeros((s, m, c * n), np.int8),
    }
    for name in ("t", "q", "qd", "tau"):
        pad = np.full((s, m, *arrays[name].shape[1:]), np.nan)
        pad[solved, 0] = arrays[name][solved]
        out[f"mode_{name}"] = pad
    out["mode_t_f"][solved, 0] = arrays["t_f"][solved]
    arm = parse_arm(job.distribution["arm"])
    for i in np.flatnonzero(solved):  # a handful of circles per record: cheap
        circles = arrays["circles"][i, : arrays["n_circles"][i]]
        sig = signature(arm, arrays["q"][i], circles)
        out["mode_signature"][i, 0, : len(sig)] = sig
    return out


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
