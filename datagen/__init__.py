"""Datasets of exact optimal trajectories: task distributions, generation jobs, storage, loading.

Public names are imported lazily so ``import armtraj.datagen`` stays cheap (PyTorch loads only
with the training dataset).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "TaskDistribution": "armtraj.datagen.distributions",
    "get_distribution": "armtraj.datagen.distributions",
    "JobConfig": "armtraj.datagen.records",
    "RunOptions": "armtraj.datagen.job",
    "run_job": "armtraj.datagen.job",
    "summary": "armtraj.datagen.job",
    "check_store": "armtraj.datagen.store",
    "TrajectoryDataset": "armtraj.datagen.dataset",
    "SplitConfig": "armtraj.datagen.dataset",
    "split_of": "armtraj.datagen.dataset",
    "load_arrays": "armtraj.datagen.dataset",
    "load_record": "armtraj.datagen.dataset",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'armtraj.datagen' has no attribute {name!r}")
