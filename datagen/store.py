"""The dataset store: one zarr (v3) group with metadata, an index, and atomically committed shards.

Layout of ``DIR``::

    DIR/zarr.json                 root group; attributes: schema, job config, versions,
                                  index {shard: {first, count, digest}} and counts by status
    DIR/shards/s00000/            one zarr group per shard of ``shard_size`` records
        index, start, goal, circles, n_circles, t, q, qd, tau, t_f, has_traj, status,
        feasible, iterations, starts_tried, starts_ok, wall_time_s, solve_time_s,
        info (canonical JSON of the deterministic non-array content), hash (per record),
        and (armtraj.dataset/2) the modes padded to M = starts: n_modes, mode_t_f (M),
        mode_t, mode_q, mode_qd, mode_tau, mode_signature (M x C_max*n, 0-padded)

A shard is written into ``DIR/shards/.tmp-*`` and renamed into place when complete, so a
process killed at any moment leaves either a whole shard or none (plus a stale temporary
folder that the next run removes). Root attributes are replaced the same way (write, rename).
Every record carries the SHA-256 of its deterministic content; :func:`check_shard` recomputes
it, so a truncated, corrupted or silently missing chunk is found and named.
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
import shutil
import uuid
from pathlib import Path
from typing import Any

import casadi
import numpy as np
import zarr

from armtraj import __version__
from armtraj.datagen.records import (
    MODE_ARRAYS,
    STATUS_CODES,
    JobConfig,
    canonical_json,
    deterministic_info,
    digest,
    record_hash,
)
from armtraj.errors import InputError
from armtraj.io import write_json

#: The schema new datasets are written with: /2 adds every record's modes.
SCHEMA = "armtraj.dataset/2"
#: Schemas read (a /1 dataset reads with its solution as its only mode, `load_arrays`).
SCHEMAS = ("armtraj.dataset/1", SCHEMA)
SHARDS = "shards"
#: Arrays read for the per-shard index (small); the rest is read only when asked for.
INDEX_ARRAYS = ("index", "status", "feasible", "has_traj", "t_f")
STATUS_NAMES = {v: k for k, v in STATUS_CODES.items()}


class StoreError(InputError):
    """A directory that is not a dataset, one made with another config, or one being written."""


def shard_name(shard: int) -> str:
    """The folder name of ``shard`` (``s00000``, ...)."""
    return f"s{shard:05d}"


def shard_path(root: str | Path, shard: int) -> Path:
    """The folder of ``shard`` in the store at ``root``."""
    return Path(root) / SHARDS / shard_name(shard)


# --- root metadata ---------------------------------------------------------------------------


def read_meta(root: str | Path) -> dict[str, Any]:
    """The root group's attributes; StoreError if ``root`` is not an armtraj dataset."""
    path = Path(root) / "zarr.json"
    if not path.is_file():
        raise StoreError(f"{root}: not an armtraj dataset (no zarr.json)")
    try:
        attrs = json.loads(path.read_text()).get("attributes", {})
    except (json.JSONDecodeError, AttributeError) as err:
        raise StoreError(f"{root}/zarr.json: unreadable ({err})") from None
    if attrs.get("schema") not in SCHEMAS:
        raise StoreError(f"{root}: not an armtraj dataset (schema {attrs.get('schema')!r})")
    return attrs


def write_meta(root: str | Path, attrs: dict[str, Any]) -> None:
    """Replace the root group's attributes atomically (write aside, rename)."""
    doc = {"attributes": attrs, "zarr_format": 3, "node_type": "group"}
    write_json(Path(root) / "zarr.json", doc, indent=1)


def versions() -> dict[str, str]:
    """Versions of what made the records, stored in the metadata."""
    return {
        "armtraj": __version__,
        "casadi": casadi.__version__,
        "numpy": np.__version__,
        "zarr": zarr.__version__,
        "python": platform.python_version(),
    }


def open_for_job(root: str | Path, job: JobConfig) -> dict[str, Any]:
    """Create the store for ``job`` or reopen it; refuse a directory made with another config."""
    root = Path(root)
    if (root / "zarr.json").exists():
        meta = read_meta(root)
        if meta["schema"] != SCHEMA:  # one schema per directory: never mix record layouts
            raise StoreError(
                f"{root} holds a {meta['schema']} dataset, written by an older armtraj; this "
                f"one writes {SCHEMA} (with modes) and does not resume it: use another --out"
            )
        old = meta.get("config", {})
        new = job.to_dict()
        if old != new:
            diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise StoreError(
                f"{root} holds a dataset made with a different config (differs in: "
                f"{', '.join(diff)}); use another --out or the original settings"
            )
        (root / SHARDS).mkdir(exist_ok=True)  # every shard removed by hand: solve them all
        return meta
    if root.exists() and any(root.iterdir()):
        raise StoreError(f"{root}: exists, is not empty and is not an armtraj dataset")
    (root / SHARDS).mkdir(parents=True, exist_ok=True)
    meta = {
        "schema": SCHEMA,
        "config": job.to_dict(),
        "versions": versions(),
        "index": {},
        "counts": {},
        "complete": False,
    }
    write_meta(root, meta)
    return meta


def lock(root: str | Path) -> Any:
    """Hold ``DIR/.lock`` for the job's lifetime; refuse a second writer of the same store.

    An flock dies with its process, so a job killed with kill -9 leaves no stale lock.
    """
    f = open(Path(root) / ".lock", "a+")  # noqa: SIM115 - held open until the job ends
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise StoreError(f"{root}: another datagen job is writing this dataset") from None
    return f


def remove_stale_temporaries(root: str | Path) -> list[str]:
    """Delete shards a killed writer left half-written; returns their names."""
    removed = []
    for path in (Path(root) / SHARDS).glob(".tmp-*"):
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path.name)
    return removed


# --- shards ----------------------------------------------------------------------------------


def write_shard(root: str | Path, job: JobConfig, shard: int, records: list[dict]) -> dict:
    """Write one shard's records (in index order) aside, then rename it into place.

    Returns the shard's index entry ``{first, count, digest, counts}``.
    """
    records = sorted(records, key=lambda r: r["index"])
    expected = list(job.shard_range(shard))
    if [r["index"] for r in records] != expected:
        raise ValueError(f"shard {shard}: records {[r['index'] for r in records]} != {expected}")
    arrays = _stack(job, records)
    final = shard_path(root, shard)
    tmp = final.parent / f".tmp-{final.name}-{uuid.uuid4().hex[:8]}"
    group = zarr.open_group(str(tmp), mode="w")
    for name, data in arrays.items():
        if data.dtype.kind == "U":  # variable-length UTF-8: the string type with a v3 spec
            arr = group.create_array(name, shape=data.shape, dtype=str, chunks=data.shape)
            arr[...] = data
        else:
            group.create_array(name, data=data, chunks=data.shape)
    entry = {
        "first": expected[0],
        "count": len(expected),
        "digest": digest(list(arrays["hash"])),
        "counts": _counts(arrays["status"]),
    }
    group.attrs.update({"shard": shard, **entry})
    if final.exists():  # a bad shard being repaired: move it out of the way first
        aside = final.parent / f".tmp-bad-{final.name}-{uuid.uuid4().hex[:8]}"
        os.replace(final, aside)
        shutil.rmtree(aside, ignore_errors=True)
    os.replace(tmp, final)
    return entry


def _stack(job: JobConfig, records: list[dict]) -> dict[str, np.ndarray]:
    n, c, big_n, m = job.n_joints, job.max_circles, job.intervals, job.starts
    s = len(records)
    nan = np.nan
    out: dict[str, np.ndarray] = {
        "index": np.array([r["index"] for r in records], np.int64),
        "start": np.full((s, n), nan),
        "goal": np.full((s, n), nan),
        "circles": np.full((s, c, 3), nan),
        "n_circles": np.zeros(s, np.int16),
        "t": np.full((s, big_n + 1), nan),
        "q": np.full((s, big_n + 1, n), nan),
        "qd": np.full((s, big_n + 1, n), nan),
        "tau": np.full((s, big_n, n), nan),
        "t_f": np.full(s, nan),
        "has_traj": np.zeros(s, bool),
        "status": np.array([STATUS_CODES[r["status"]] for r in records], np.int8),
        "feasible": np.array([bool(r["verify"] and r["verify"]["feasible"]) for r in records]),
        "iterations": np.array([r["iterations"] for r in records], np.int32),
        "starts_tried": np.array([r["starts_tried"] for r in records], np.int16),
        "starts_ok": np.array([r["starts_ok"] for r in records], np.int16),
        "wall_time_s": np.array([r["wall_time_s"] for r in records], np.float64),
        "solve_time_s": np.array([r["solve_time_s"] for r in records], np.float64),
        "n_modes": np.zeros(s, np.int16),
        "mode_t_f": np.full((s, m), nan),
        "mode_t": np.full((s, m, big_n + 1), nan),
        "mode_q": np.full((s, m, big_n + 1, n), nan),
        "mode_qd": np.full((s, m, big_n + 1, n), nan),
        "mode_tau": np.full((s, m, big_n, n), nan),
        "mode_signature": np.zeros((s, m, c * n), np.int8),
    }
    infos, hashes = [], []
    for i, r in enumerate(records):
        task = r["task"]
        if task is not None:
            out["start"][i] = task["start"]
            out["goal"][i] = task["goal"]
            k = len(task["circles"])
            out["n_circles"][i] = k
            if k:
                out["circles"][i, :k] = task["circles"]
        if r["t"] is not None:
            if len(r["t"]) != big_n + 1:
                got = len(r["t"]) - 1
                raise ValueError(f"record {r['index']}: {got} intervals, expected {big_n}")
            out["has_traj"][i] = True
            for name in ("t", "q", "qd", "tau"):
                out[name][i] = r[name]
            out["t_f"][i] = r["t"][-1]
        modes = r["modes"]
        if len(modes) > m:
            raise ValueError(f"record {r['index']}: {len(modes)} modes, at most {m} (starts)")
        out["n_modes"][i] = len(modes)
        for k, mode in enumerate(modes):
            if len(mode["t"]) != big_n + 1:  # `records._mode_records` keeps only these
                raise ValueError(f"record {r['index']}: mode {k} is not on the {big_n} grid")
            out["mode_t_f"][i, k] = mode["t"][-1]
            for name in ("t", "q", "qd", "tau"):
                out[f"mode_{name}"][i, k] = mode[name]
            out["mode_signature"][i, k, : len(mode["signature"])] = mode["signature"]
        info = deterministic_info(r)
        infos.append(canonical_json(info))
        arrays = {k: r[k] for k in ("t", "q", "qd", "tau")}
        hashes.append(record_hash(info, {**arrays, **{k: out[k][i] for k in MODE_ARRAYS}}))
    out["info"] = np.array(infos, dtype=object).astype(str)
    out["hash"] = np.array(hashes).astype(str)
    return out


def _counts(status: np.ndarray) -> dict[str, int]:
    return {name: int(np.sum(status == code)) for name, code in STATUS_CODES.items()}


def read_shard(root: str | Path, shard: int, names: tuple[str, ...] | None = None) -> dict:
    """Arrays of one shard (all, or only ``names``); raises on unreadable data."""
    group = zarr.open_group(str(shard_path(root, shard)), mode="r")
    keys = names or tuple(group.array_keys())
    return {k: group[k][...] for k in keys}


def shard_attrs(root: str | Path, shard: int) -> dict[str, Any]:
    """The attributes of one shard's group (its index entry, written with it)."""
    return dict(zarr.open_group(str(shard_path(root, shard)), mode="r").attrs)


def check_shard(root: str | Path, job: JobConfig, shard: int, entry: dict | None) -> str:
    """'' if the shard is whole and matches its hashes (and index entry), else what is wrong."""
    path = shard_path(root, shard)
    if not path.is_dir():
        return "missing"
    try:
        data = read_shard(root, shard)
    except Exception as err:  # noqa: BLE001 - any read failure means a damaged shard
        return f"unreadable, truncated or corrupted ({type(err).__name__}: {err})"
    expected = list(job.shard_range(shard))
    required = {"index", "info", "hash", "has_traj", "t", "q", "qd", "tau", "status"}
    with_modes = read_meta(root)["schema"] != "armtraj.dataset/1"
    if with_modes:
        required |= set(MODE_ARRAYS)
    if not required <= set(data):
        return f"incomplete: arrays {sorted(required - set(data))} missing"
    if data["index"].tolist() != expected:
        return f"wrong indices (expected {expected[0]}..{expected[-1]})"
    for i in range(len(expected)):
        try:
            info = json.loads(str(data["info"][i]))
        except json.JSONDecodeError:
            return f"corrupted: record {expected[i]} has unreadable info"
        has = bool(data["has_traj"][i])
        arrays = {k: (data[k][i] if has else None) for k in ("t", "q", "qd", "tau")}
        if with_modes:
            arrays.update({k: data[k][i] for k in MODE_ARRAYS})
            if len(info.get("modes", ())) != int(data["n_modes"][i]):
                return f"corrupted: record {expected[i]} mode count does not match its info"
        if record_hash(info, arrays) != str(data["hash"][i]):
            return f"corrupted: record {expected[i]} does not match its hash"
        if STATUS_CODES.get(info["status"]) != int(data["status"][i]):
            return f"corrupted: record {expected[i]} status does not match its info"
    if entry is not None and entry.get("digest") != digest([str(h) for h in data["hash"]]):
        return "corrupted: digest differs from the index"
    return ""


def check_store(root: str | Path) -> dict[str, Any]:
    """Check every expected shard: ``{"problems": {name: what}, "stale": [...], "ok": int}``."""
    meta = read_meta(root)
    job = JobConfig.from_dict(meta["config"])
    problems: dict[str, str] = {}
    ok = 0
    for shard in range(job.n_shards):
        entry = meta.get("index", {}).get(shard_name(shard))
        what = check_shard(root, job, shard, entry)
        if what:
            problems[shard_name(shard)] = what
        else:
            ok += 1
    stale = sorted(p.name for p in (Path(root) / SHARDS).glob(".tmp-*"))
    return {"problems": problems, "stale": stale, "ok": ok, "expected": job.n_shards}


def committed_shards(root: str | Path) -> list[int]:
    """Shards listed in the index, in order."""
    meta = read_meta(root)
    return sorted(int(name[1:]) for name in meta.get("index", {}))
