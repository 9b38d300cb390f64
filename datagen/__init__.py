"""Datasets of exact optimal trajectories: task distributions, generation jobs, storage, loading.

Public names are imported lazily so ``import armtraj.datagen`` stays cheap (PyTorch loads only
with the training dataset).
"""

from __future__ import annotations

from armtraj._exports import lazy_exports

_EXPORTS = {
    "TaskDistribution": "armtraj.datagen.distributions",
    "get_distribution": "armtraj.datagen.distributions",
    "JobConfig": "armtraj.datagen.records",
    "TaskSolver": "armtraj.datagen.records",
    "RunOptions": "armtraj.datagen.job",
    "run_job": "armtraj.datagen.job",
    "summary": "armtraj.datagen.job",
    "check_store": "armtraj.datagen.store",
    "TrajectoryDataset": "armtraj.datagen.torch_dataset",
    "SplitConfig": "armtraj.datagen.dataset",
    "split_of": "armtraj.datagen.dataset",
    "load_arrays": "armtraj.datagen.dataset",
    "load_record": "armtraj.datagen.dataset",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
