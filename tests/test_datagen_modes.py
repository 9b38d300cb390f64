"""Datasets with every mode (armtraj.dataset/2), and reading armtraj.dataset/1 datasets.

One tiny job (2 tasks, 3 starts, one circle per task) is solved twice in worker processes;
its second task has two verified modes. The /1 store is the /2 one rewritten by hand to the
old layout: no mode arrays, no ``modes`` in the info, hashes as /1 computed them.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from armtraj.datagen import check_store, load_arrays, run_job, store, summary
from armtraj.datagen.distributions import TaskDistribution, get_distribution
from armtraj.datagen.job import RunOptions
from armtraj.datagen.records import MODE_ARRAYS, JobConfig, canonical_json, record_hash
from armtraj.ocp.homotopy import signature
from armtraj.problem import parse_arm

STARTS, N_TASKS = 3, 2


@pytest.fixture(scope="module")
def job() -> JobConfig:
    base = get_distribution("hera-reach").to_dict()
    dist = TaskDistribution.from_dict({**base, "name": "tiny", "circle_count": [1, 1]})
    # seed 1: task 1 has two verified modes (found by a search over seeds)
    return JobConfig.create(dist.to_dict(), 1, N_TASKS, starts=STARTS, time_limit=20, shard_size=1)


@pytest.fixture(scope="module")
def modes_store(job, tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("modes") / "ds"
    result = run_job(root, job, RunOptions(workers=2, progress="none"))
    return root, result


def test_modes_are_stored_with_shapes_and_signatures(job, modes_store):
    root, result = modes_store
    assert store.read_meta(root)["schema"] == "armtraj.dataset/2"
    assert result["complete"] and check_store(root)["problems"] == {}
    a = load_arrays(root, None, solved_only=False)
    r, big_n, n, c = N_TASKS, job.intervals, job.n_joints, job.max_circles
    assert a["n_modes"].shape == (r,) and a["mode_t_f"].shape == (r, STARTS)
    assert a["mode_t"].shape == (r, STARTS, big_n + 1)
    assert a["mode_q"].shape == a["mode_qd"].shape == (r, STARTS, big_n + 1, n)
    assert a["mode_tau"].shape == (r, STARTS, big_n, n)
    assert a["mode_signature"].shape == (r, STARTS, c * n) and a["mode_signature"].dtype == np.int8
    assert a["n_modes"].max() >= 2
    assert result["modes"]["2"] + result["modes"]["3+"] >= 1
    arm = parse_arm(job.distribution["arm"])
    for i in range(r):
        k = int(a["n_modes"][i])
        solved = a["status"][i] == 0 and a["feasible"][i]
        assert k >= 1 if solved else k == 0
        if k:  # mode 0 is the record's solution
            assert np.array_equal(a["mode_q"][i, 0], a["q"][i])
            assert np.array_equal(a["mode_tau"][i, 0], a["tau"][i])
        assert np.all(np.isnan(a["mode_t_f"][i, k:])) and np.all(np.isnan(a["mode_q"][i, k:]))
        assert np.all(a["mode_signature"][i, k:] == 0)
        circles = a["circles"][i][a["circle_mask"][i]]
        for m in range(k):
            assert a["mode_t_f"][i, m] == a["mode_t"][i, m, -1]
            sig = signature(arm, a["mode_q"][i, m], circles)
            assert tuple(a["mode_signature"][i, m, : len(sig)]) == sig
            assert set(sig) <= {1, -1} and np.all(a["mode_signature"][i, m, len(sig) :] == 0)
    for split in ("train", "val", "test"):  # with 2 records some split is empty
        part = load_arrays(root, split)
        assert part["mode_q"].shape[1:] == (STARTS, big_n + 1, n)
        assert part["mode_signature"].shape[1:] == (STARTS, c * n)


def test_a_second_run_reproduces_the_modes_bit_for_bit(job, modes_store, tmp_path):
    again = run_job(tmp_path / "ds", job, RunOptions(workers=2, progress="none"))
    assert again["digest"] == modes_store[1]["digest"] is not None


def _rewrite_as_v1(root: Path, job: JobConfig) -> None:
    """The old layout: mode arrays gone, ``modes`` dropped from the info, /1 hashes."""
    meta = store.read_meta(root)
    for shard in range(job.n_shards):
        path = store.shard_path(root, shard)
        group = zarr.open_group(str(path), mode="r+")
        data = store.read_shard(root, shard, ("info", "has_traj", "t", "q", "qd", "tau"))
        infos, hashes = [], []
        for i in range(len(data["info"])):
            info = json.loads(str(data["info"][i]))
            info.pop("modes")
            has = bool(data["has_traj"][i])
            arrays = {k: (data[k][i] if has else None) for k in ("t", "q", "qd", "tau")}
            infos.append(canonical_json(info))
            hashes.append(record_hash(info, arrays))
        for name in MODE_ARRAYS:
            del group[name]
        for name, values in (("info", infos), ("hash", hashes)):
            del group[name]
            arr = group.create_array(name, shape=(len(values),), dtype=str, chunks=(len(values),))
            arr[...] = np.array(values)
        entry = meta["index"][store.shard_name(shard)]
        entry["digest"] = store.digest(hashes)
        group.attrs.update({"digest": entry["digest"]})
    meta["schema"] = "armtraj.dataset/1"
    store.write_meta(root, meta)


def test_a_v1_dataset_reads_with_its_solution_as_its_one_mode(job, modes_store, tmp_path):
    root = tmp_path / "old"
    shutil.copytree(modes_store[0], root)
    _rewrite_as_v1(root, job)
    assert check_store(root)["problems"] == {}
    new, old = load_arrays(modes_store[0], None), load_arrays(root, None)
    assert set(old) == set(new)
    for name in old:
        assert old[name].shape[1:] == new[name].shape[1:], name
    assert np.all(old["n_modes"] == 1)
    assert np.array_equal(old["mode_q"][:, 0], old["q"])
    assert np.array_equal(old["mode_signature"][:, 0], new["mode_signature"][:, 0])
    assert np.all(np.isnan(old["mode_q"][:, 1:]))
    info = summary(root)
    assert info["digest"] is not None and info["modes"]["1"] == len(old["index"])
    # resuming it with this armtraj would mix layouts: refused, clearly
    with pytest.raises(store.StoreError, match="armtraj.dataset/1"):
        run_job(root, job, RunOptions(workers=1, progress="none"))


def test_an_answer_on_a_finer_grid_is_a_failed_record_not_a_crash(job, monkeypatch):
    # The exact solver doubles N to repair an answer the verifier rejects; a record holds the
    # job's N, so such an answer is recorded as failed (with why), and the job goes on.
    from armtraj.datagen import records
    from armtraj.trajectory import Trajectory

    finer = 2 * job.intervals
    answer = Trajectory(
        t=np.linspace(0.0, 1.0, finer + 1),
        q=np.zeros((finer + 1, 2)),
        qd=np.zeros((finer + 1, 2)),
        tau=np.zeros((finer, 2)),
        status="ok",
        method="exact",
    )
    monkeypatch.setattr(records, "solve_modes", lambda *args, **kwargs: (answer, [answer]))
    rec = records.TaskSolver(job).record(0)
    assert rec["status"] == "failed"
    assert f"N={finer}, finer than the dataset's N={job.intervals}" in rec["message"]
