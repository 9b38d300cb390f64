"""Dataset generation as a user runs it: `armtraj datagen` and `armtraj dataset` in subprocesses.

Sizes are tiny (4 tasks, one per shard) and the distribution has one circle per task, so every
worker builds a single OCP. One reference run is shared by the module; every other run must
reproduce its digest: resumed after kill -9, repaired after corruption, on Ray. Crashing and
hanging workers come from the solver in ``datagen_faults.py`` (``--task-solver``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import datagen_faults
import numpy as np
import pytest

CLI = [sys.executable, "-m", "armtraj.cli"]
N, SHARD = 4, 1


def armtraj(
    *args: str, env: dict | None = None, timeout: float = 240
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def datagen_args(dist: Path, out: Path, *extra: str) -> list[str]:
    return [
        "datagen",
        "--distribution",
        str(dist),
        "--n",
        str(N),
        "--seed",
        "5",
        "--out",
        str(out),
        "--shard-size",
        str(SHARD),
        "--time-limit",
        "20",
        "--progress",
        "log",
        *extra,
    ]


def faulty(fault: str) -> tuple[list[str], dict]:
    """Arguments and environment of a run whose workers use ``datagen_faults`` with ``fault``."""
    path = os.pathsep.join(filter(None, [str(Path(__file__).parent), os.environ.get("PYTHONPATH")]))
    env = {"PYTHONPATH": path, datagen_faults.FAULT_ENV: fault}
    return ["--task-solver", datagen_faults.SPEC], env


def info(path: Path) -> dict:
    """`dataset info --json` without a subprocess (the CLI itself is run in the reference)."""
    from armtraj.datagen import summary

    return summary(path)


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("dist") / "tiny.yaml"
    path.write_text("name: tiny\ncircle_count: [1, 1]\n")
    return path


@pytest.fixture(scope="module")
def reference(dist, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ref") / "ds"
    proc = armtraj(*datagen_args(dist, out, "--workers", "2"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("committed") == N // SHARD  # a log line per shard off a TTY
    cli = armtraj("dataset", "info", str(out), "--json")
    assert cli.returncode == 0, cli.stderr
    summary = json.loads(cli.stdout)
    assert summary == json.loads(json.dumps(info(out)))
    return out, summary


def test_reference_records_and_reading(reference):
    out, summary = reference
    assert summary["complete"] and summary["records"] == N
    assert sum(summary["counts"].values()) == N  # nothing dropped: every task is a record
    assert summary["digest"] and len(summary["digest"]) == 64
    assert summary["config"]["distribution"]["name"] == "tiny"
    assert {"armtraj", "casadi"} <= set(summary["versions"])

    from armtraj.datagen import TrajectoryDataset, load_arrays, load_record, split_of

    everything = load_arrays(out, None, solved_only=False)
    assert everything["index"].tolist() == list(range(N))
    assert everything["circle_mask"].sum(axis=1).tolist() == [1] * N
    solved = load_arrays(out, None)
    assert len(solved["index"]) == summary["verified_feasible"] > 0
    assert np.all(solved["status"] == 0) and np.all(solved["feasible"])
    assert solved["q"].shape == (len(solved["index"]), 51, 2)
    assert np.allclose(solved["t"][:, -1], solved["t_f"])
    # the splits partition the records, by index alone
    parts = [
        load_arrays(out, s, solved_only=False)["index"].tolist() for s in ("train", "val", "test")
    ]
    assert sorted(sum(parts, [])) == list(range(N))
    for name, part in zip(("train", "val", "test"), parts, strict=True):
        assert all(split_of(i) == name for i in part)
    ds = TrajectoryDataset(out, split=None)
    item = ds[0]
    assert int(item["index"]) == int(solved["index"][0])
    assert np.array_equal(item["tau"].numpy(), solved["tau"][0])
    # a stored record rebuilds its problem, and its trajectory passes the verifier again
    from armtraj.check.verifier import verify

    problem, traj, rec = load_record(out, int(solved["index"][0]))
    assert rec["verify"]["feasible"] and verify(problem, traj).feasible


def test_resume_after_kill_9_is_identical(dist, reference, tmp_path):
    out = tmp_path / "ds"
    args = [*CLI, *datagen_args(dist, out, "--workers", "1")]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "shards" / "s00000"
    deadline = time.monotonic() + 180
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the job ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)  # the driver dies mid-run, shards half done
    proc.wait()
    assert info(out)["complete"] is False
    resumed = armtraj(*datagen_args(dist, out, "--workers", "1"))
    assert resumed.returncode == 0, resumed.stderr
    # only the missing shards were solved again
    assert "s00000 committed" not in resumed.stderr
    assert info(out)["digest"] == reference[1]["digest"]


def test_check_names_damaged_shards_and_rerun_repairs(dist, reference, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(reference[0], out)
    chunk = out / "shards" / "s00001" / "q" / "c" / "0" / "0" / "0"
    chunk.write_bytes(chunk.read_bytes()[:10])  # truncated
    tau = out / "shards" / "s00000" / "tau" / "c" / "0" / "0" / "0"
    data = bytearray(tau.read_bytes())
    data[-5] ^= 0xFF  # one flipped byte: decodes or not, the hash catches it
    tau.write_bytes(bytes(data))
    shutil.rmtree(out / "shards" / "s00002")  # missing
    proc = armtraj("dataset", "check", str(out))
    assert proc.returncode == 1
    lines = proc.stdout.splitlines()
    assert any("s00000" in line and "corrupt" in line for line in lines), proc.stdout
    assert any("s00001" in line and ("truncated" in line or "corrupt" in line) for line in lines)
    assert any("s00002" in line and "missing" in line for line in lines)
    assert info(out)["digest"] is None
    assert "s00003" not in proc.stdout  # the whole shard is not blamed
    # the rerun repairs; a worker that crashes once on a task is replaced and the task retried
    marker = tmp_path / "crashed"
    extra, env = faulty(f"crash-once:1:{marker}")
    rerun = armtraj(*datagen_args(dist, out, "--workers", "1", *extra), env=env)
    assert rerun.returncode == 0, rerun.stderr
    assert marker.exists()
    assert "s00003 committed" not in rerun.stderr  # only the damaged shards are solved again
    assert armtraj("dataset", "check", str(out)).returncode == 0
    assert info(out)["digest"] == reference[1]["digest"]


def test_other_config_is_refused(dist, reference):
    proc = armtraj(*[a if a != "5" else "6" for a in datagen_args(dist, reference[0])])
    assert proc.returncode == 2
    assert "different config" in proc.stderr and "seed" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = armtraj("dataset", "info", str(reference[0].parent))
    assert proc.returncode == 2 and "not an armtraj dataset" in proc.stderr


def test_bad_input_is_a_clear_error(tmp_path):
    proc = armtraj(
        "datagen", "--distribution", "nope", "--n", "2", "--seed", "1", "--out", str(tmp_path / "x")
    )
    assert proc.returncode == 2 and "nope" in proc.stderr and "Traceback" not in proc.stderr
    proc = armtraj("datagen", "--n", "0", "--seed", "1", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "n: must be at least 1" in proc.stderr
    proc = armtraj(
        "datagen", "--n", "2", "--seed", "1", "--out", str(tmp_path / "x"), "--task-solver", "no:pe"
    )
    assert proc.returncode == 2 and "cannot import 'no'" in proc.stderr
    assert not (tmp_path / "x").exists()


def test_a_dataset_with_the_old_inf_strings_still_checks(dist, tmp_path):
    """armtraj 0.1 stored infinite numbers of a record's info as "inf"; now they are null. A
    record is hashed from its stored text, so such a dataset still reads and checks."""
    from armtraj.datagen import check_store, load_record, store
    from armtraj.datagen.distributions import get_distribution
    from armtraj.datagen.records import JobConfig, canonical_json, failed_record

    assert canonical_json({"gap": math.inf, "x": [math.nan]}) == '{"gap":null,"x":[null]}'
    job = JobConfig.create(get_distribution(str(dist)).to_dict(), 5, 1, shard_size=1)
    record = failed_record(job, 0, "written by armtraj 0.1", 0.0)
    record["verify"] = {"feasible": False, "circle_gap": "inf", "torque_ratio": "-inf"}
    root = tmp_path / "old"
    meta = store.open_for_job(root, job)
    meta["index"] = {"s00000": store.write_shard(root, job, 0, [record])}
    store.write_meta(root, meta)
    assert check_store(root)["problems"] == {}
    assert load_record(root, 0)[2]["verify"]["circle_gap"] == "inf"
    proc = armtraj("dataset", "check", str(root))
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_custom_distribution_file_is_validated(tmp_path):
    bad = tmp_path / "bad.yaml"
    for text, words in [
        ("circle_count: [1]", "circle_count: expected 2 values"),
        ("goal_ranges: [[0, 1]]", "goal_ranges: expected 2"),
        ("clearance: -1", "clearance: must not be negative"),
        ("colour: red", "unknown keys ['colour']"),
        ("arm: [1, 2", "cannot parse"),
    ]:
        bad.write_text(text + "\n")
        proc = armtraj(
            "datagen",
            "--distribution",
            str(bad),
            "--n",
            "1",
            "--seed",
            "0",
            "--out",
            str(tmp_path / "x"),
        )
        assert proc.returncode == 2 and words in proc.stderr, (text, proc.stderr)
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists()


def test_second_writer_is_refused(dist, reference):
    from armtraj.datagen.store import lock

    with lock(reference[0]):
        proc = armtraj(*datagen_args(dist, reference[0]))
    assert proc.returncode == 2 and "another datagen job" in proc.stderr


def test_time_limit_records_failed_with_reason(dist, tmp_path):
    out = tmp_path / "ds"
    args = datagen_args(dist, out, "--workers", "1")
    args[args.index("--n") + 1] = "1"
    args[args.index("--time-limit") + 1] = "0.001"
    proc = armtraj(*args)
    assert proc.returncode == 0, proc.stderr
    summary = info(out)
    assert summary["counts"]["failed"] == 1
    from armtraj.datagen import load_record

    _, _, rec = load_record(out, 0)
    assert rec["status"] == "failed" and "CpuTime" in rec["message"]


def test_ray_backend_gives_the_same_digest(dist, reference, tmp_path):
    out = tmp_path / "ds"
    marker = tmp_path / "crashed"
    extra, env = faulty(f"crash-once:1:{marker}")
    proc = armtraj(
        *datagen_args(dist, out, "--workers", "2", "--backend", "ray", *extra), env=env, timeout=400
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert marker.exists()  # a Ray worker died on task 2 and Ray retried it
    assert info(out)["digest"] == reference[1]["digest"]


def test_plot(reference, tmp_path):
    fig = tmp_path / "fig.png"
    proc = armtraj("dataset", "plot", str(reference[0]), "-o", str(fig))
    assert proc.returncode == 0, proc.stderr
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 20_000


@pytest.mark.slow
def test_hanging_worker_is_stopped_and_recorded(dist, tmp_path):
    """The worker guard (starts x time limit + 30 s) stops a task the solver cannot."""
    out = tmp_path / "ds"
    extra, env = faulty("hang:0")
    args = datagen_args(dist, out, "--workers", "1", *extra)
    args[args.index("--n") + 1] = "2"
    args[args.index("--time-limit") + 1] = "1"
    began = time.monotonic()
    proc = armtraj(*args, env=env)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - began < 120
    from armtraj.datagen import load_record

    _, traj, rec = load_record(out, 0)
    assert rec["status"] == "failed" and rec["message"].startswith("time limit")
    assert traj is None and rec["task"] is not None  # the task is still there to rebuild
    assert load_record(out, 1)[2]["status"] == "ok"  # the next task ran on a fresh worker


def test_splits_are_a_stable_hash_partition():
    from armtraj.datagen import SplitConfig, split_of

    names = [split_of(i) for i in range(20_000)]
    assert names == [split_of(i) for i in range(20_000)]  # a pure function of the index
    share = {s: names.count(s) / len(names) for s in ("train", "val", "test")}
    assert abs(share["train"] - 0.8) < 0.01 and abs(share["val"] - 0.1) < 0.01
    other = [split_of(i, SplitConfig(salt="other")) for i in range(2_000)]
    assert other != names[:2_000]  # the salt reshuffles the assignment as a whole
    assert {split_of(i, SplitConfig(train=1.0, val=0.0)) for i in range(100)} == {"train"}
    with pytest.raises(ValueError, match="train \\+ val <= 1"):
        SplitConfig(train=0.9, val=0.2)


@pytest.mark.slow
def test_ray_address_of_a_running_cluster(dist, reference, tmp_path):
    """--address joins a cluster the job did not start, and leaves it running."""
    head_py = tmp_path / "head.py"
    head_py.write_text(
        "import sys, ray\n"
        "ctx = ray.init(num_cpus=2, include_dashboard=False)\n"
        "print(ctx.address_info['gcs_address'], flush=True)\n"
        "sys.stdin.read()\n"
        "print(ray.is_initialized(), flush=True)\n"
        "ray.shutdown()\n"
    )
    head = subprocess.Popen(
        [sys.executable, str(head_py)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        address = head.stdout.readline().strip()
        out = tmp_path / "ds"
        proc = armtraj(*datagen_args(dist, out, "--backend", "ray", "--address", address))
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "Connecting to existing Ray cluster" in proc.stderr
        assert info(out)["digest"] == reference[1]["digest"]
    finally:
        head.stdin.close()
        assert head.stdout.readline().strip() == "True"  # the cluster outlived the job
        head.wait(timeout=60)
