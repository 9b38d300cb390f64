"""The PyTorch ``Dataset`` over a store, lazy: records are read shard by shard.

The index of the selection is read once (`armtraj.datagen.dataset.DatasetIndex`), and a small
cache keeps the last shards decoded so sequential and shuffled-within-shard access stay cheap.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from armtraj.datagen import store
from armtraj.datagen.dataset import STORED, DatasetIndex, SplitConfig


class _ShardCache:
    """The last few shards' arrays, decoded."""

    def __init__(self, root: Path, size: int = 2):
        self.root, self.size = root, size
        self.data: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    def get(self, shard: int) -> dict[str, np.ndarray]:
        """The arrays of ``shard``, read on a miss."""
        if shard in self.data:
            self.data.move_to_end(shard)
            return self.data[shard]
        arrays = store.read_shard(self.root, shard, STORED)
        self.data[shard] = arrays
        if len(self.data) > self.size:
            self.data.popitem(last=False)
        return arrays


def _row(arrays: dict[str, np.ndarray], row: int) -> dict[str, Any]:
    k = int(arrays["n_circles"][row])
    mask = np.zeros(arrays["circles"].shape[1], bool)
    mask[:k] = True
    out = {name: arrays[name][row] for name in STORED if name != "n_circles"}
    out["circle_mask"] = mask
    return out


class TrajectoryDataset(Dataset):
    """Map-style PyTorch ``Dataset`` over a store, lazy: records are read shard by shard.

    Items are dicts of tensors: ``index`` (int64), ``start``, ``goal`` (n), ``circles``
    (C_max x 3, NaN where masked), ``circle_mask`` (C_max, bool), ``t_f`` (scalar), ``t``
    (N+1), ``q``, ``qd`` (N+1 x n), ``tau`` (N x n, piecewise constant), ``status`` (int8:
    0 ok, 1 infeasible, 2 failed), ``feasible`` (bool). Unsolved records (``solved_only=False``)
    carry NaN trajectories. Safe with ``DataLoader(num_workers>0)``: each worker opens its
    own shards.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        *,
        solved_only: bool = True,
        splits: SplitConfig | None = None,
        dtype: Any = None,
    ):
        self.root = Path(root)
        self.index = DatasetIndex(self.root, split, solved_only=solved_only, splits=splits)
        self.dtype = dtype
        self._cache: _ShardCache | None = None

    def __len__(self) -> int:
        """Number of selected records."""
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        """Item ``i`` of the selection as a dict of tensors (see the class docstring)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} records")
        if self._cache is None:
            self._cache = _ShardCache(self.root)
        shard, row = self.index.rows[i]
        item = _row(self._cache.get(shard), row)
        out = {}
        for name, value in item.items():
            tensor = torch.as_tensor(np.asarray(value))
            if self.dtype is not None and tensor.is_floating_point():
                tensor = tensor.to(self.dtype)
            out[name] = tensor
        return out

    def __getstate__(self) -> dict[str, Any]:  # DataLoader workers: no decoded shards pickled
        state = dict(self.__dict__)
        state["_cache"] = None
        return state
