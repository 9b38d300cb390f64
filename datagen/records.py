"""One dataset record: a task solved with the exact OCP, verified, and hashed.

A record is a plain dict (numpy arrays and JSON-able values) so it crosses process and Ray
boundaries cheaply. Its *deterministic content* (task, solution, modes, status, iterations,
starts, verifier report) is hashed with :func:`record_hash`; wall times are kept but not hashed, so
two runs of the same job give equal hashes record for record.
"""

from __future__ import annotations

import hashlib
import importlib
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from armtraj.check.verifier import verify
from armtraj.datagen.distributions import TaskDistribution
from armtraj.errors import InputError
from armtraj.io import dumps, jsonable
from armtraj.ocp.exact import solve_modes
from armtraj.ocp.structure import OCPConfig
from armtraj.trajectory import Trajectory

#: Status names and their integer codes in the store (order fixed by the schema).
STATUS_CODES = {"ok": 0, "infeasible": 1, "failed": 2}
#: Trajectory fields each stored mode holds.
MODE_FIELDS = ("t", "q", "qd", "tau")
#: The stored per-record mode arrays (armtraj.dataset/2), padded to ``job.starts`` modes.
MODE_ARRAYS = (
    "n_modes",
    "mode_t_f",
    "mode_t",
    "mode_q",
    "mode_qd",
    "mode_tau",
    "mode_signature",
)
#: Extra wall time (s) the worker guard allows beyond ``starts * time_limit``: OCP build, verify.
GUARD_GRACE_S = 30.0


@dataclass(frozen=True)
class JobConfig:
    """Everything that fixes a dataset's content; a directory holds one job config only."""

    distribution: dict[str, Any]  #: the distribution's full config (``TaskDistribution.to_dict``)
    seed: int  #: task seed; task ``i`` is ``distribution.sample(seed, i)``
    n: int  #: number of tasks, indices ``0 .. n-1``
    starts: int = 1  #: multi-start count of the exact OCP
    time_limit: float = 60.0  #: per-start solver CPU limit (s); the worker guard adds a margin
    shard_size: int = 64  #: records per shard (the unit that is committed atomically)
    ocp: dict[str, Any] = field(default_factory=dict)  #: resolved ``OCPConfig`` as a dict

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n: must be at least 1, got {self.n}")
        if self.seed < 0:
            raise ValueError(f"seed: must not be negative, got {self.seed}")
        if self.starts < 1:
            raise ValueError(f"starts: must be at least 1, got {self.starts}")
        if not (math.isfinite(self.time_limit) and self.time_limit > 0):
            raise ValueError(f"time_limit: must be positive seconds, got {self.time_limit}")
        if self.shard_size < 1:
            raise ValueError(f"shard_size: must be at least 1, got {self.shard_size}")

    @classmethod
    def create(
        cls,
        distribution: dict[str, Any],
        seed: int,
        n: int,
        starts: int = 1,
        time_limit: float = 60.0,
        shard_size: int = 64,
    ) -> JobConfig:
        """A config with the OCP settings resolved from the current ``OCPConfig`` defaults."""
        ocp = asdict(OCPConfig(max_cpu_time=float(time_limit)))
        return cls(
            distribution, int(seed), int(n), int(starts), float(time_limit), int(shard_size), ocp
        )

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON values (tuples as lists), as the store's metadata holds it."""
        return jsonable(asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> JobConfig:
        """The config of a `to_dict` mapping."""
        return cls(**d)

    @property
    def n_shards(self) -> int:
        """Number of shards of ``shard_size`` records (the last one may be shorter)."""
        return -(-self.n // self.shard_size)

    def shard_range(self, shard: int) -> range:
        """The task indices of ``shard``."""
        lo = shard * self.shard_size
        return range(lo, min(lo + self.shard_size, self.n))

    @property
    def guard_s(self) -> float:
        """Wall-time limit of one task in a worker before the worker is killed."""
        return self.starts * self.time_limit + GUARD_GRACE_S

    @property
    def n_joints(self) -> int:
        """Joints of the distribution's arm."""
        return len(self.distribution["goal_ranges"])

    @property
    def max_circles(self) -> int:
        """The most circles a task can have (the store's padded width)."""
        return int(self.distribution["circle_count"][1])

    @property
    def intervals(self) -> int:
        """N, the OCP's constant-torque intervals."""
        return int(self.ocp["N"])


class RecordSolver(Protocol):
    """What a worker process holds: ``record(index)`` gives the record of task ``index``."""

    def record(self, index: int) -> dict[str, Any]:
        """The record of task ``index``; never raises for a solver or task failure."""
        ...


#: ``make(job) -> solver``: builds a worker process's solver of ``job``'s tasks once.
SolverFactory = Callable[[JobConfig], RecordSolver]


class TaskSolver:
    """Solves records of one job in one process; the OCP is built on first use and reused."""

    def __init__(self, job: JobConfig):
        self.job = job
        self.distribution = TaskDistribution.from_dict(job.distribution)
        # JSON turned any tuple field into a list; the OCP cache needs hashable configs
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in job.ocp.items()}
        self.ocp_config = OCPConfig(**fields)

    def record(self, index: int) -> dict[str, Any]:
        """The record of task ``index``; never raises for a solver or task failure."""
        began = time.perf_counter()
        try:
            problem = self.distribution.sample(self.job.seed, index)
        except InputError as err:
            return failed_record(self.job, index, f"task draw: {err}", time.perf_counter() - began)
        # the answer is `solve`'s whatever the modes; with one start it is the only mode
        traj, modes = solve_modes(problem, self.job.starts, config=self.ocp_config)
        if len(traj.t) and traj.n_intervals != self.job.intervals:
            # Repaired on a finer grid (N doubled to pass the verifier): a record holds the
            # job's N intervals, and a resampled trajectory would not be the verified one.
            why = (
                f"answered on N={traj.n_intervals}, finer than the dataset's "
                f"N={self.job.intervals}: not stored ({traj.status}: {traj.message})"
            )
            return failed_record(self.job, index, why, time.perf_counter() - began)
        # The solver verified its answer already (the same call on the same t and tau): its
        # report is reused, a whole simulation per task saved; the others are verified here.
        report = traj.extra.get("verify") or verify(problem, traj).to_dict()
        wall = time.perf_counter() - began
        has_traj = len(traj.t) > 0
        return {
            "index": int(index),
            "task": problem.to_dict(),
            "t": traj.t if has_traj else None,
            "q": traj.q if has_traj else None,
            "qd": traj.qd if has_traj else None,
            "tau": traj.tau if has_traj else None,
            "status": traj.status,
            "message": traj.message,
            "iterations": int(traj.iterations),
            "starts_tried": int(traj.extra.get("starts_tried", 0)),
            "starts_ok": int(traj.extra.get("starts_ok", 0)),
            "start_t_f": traj.extra.get("start_t_f", []),
            "modes": _mode_records(modes, self.job.intervals),
            "verify": report,
            "wall_time_s": wall,
            "solve_time_s": float(traj.solve_time_s),
        }


def _mode_records(modes: list[Trajectory], intervals: int) -> list[dict[str, Any]]:
    """The modes as record entries; mode 0 (the answer) always, the others on the job's grid.

    A mode that `solve` refined to a finer grid (N doubled to pass the verifier) cannot be
    stored on the job's N grid: it is skipped, not resampled (a resampled trajectory would no
    longer be the verified one). Mode 0 is the record's own solution, stored or refused with it.
    """
    out = []
    for k, m in enumerate(modes):
        if k and m.n_intervals != intervals:
            continue
        out.append(
            {
                "start": int(m.extra["start"]),
                "signature": [int(v) for v in m.extra["signature"]],
                **{name: np.asarray(getattr(m, name)) for name in MODE_FIELDS},
            }
        )
    return out


def failed_record(job: JobConfig, index: int, message: str, wall_time_s: float) -> dict[str, Any]:
    """A ``failed`` record for a task that produced no result (time limit, dead worker)."""
    try:
        task = TaskDistribution.from_dict(job.distribution).sample(job.seed, index).to_dict()
    except InputError:
        task = None
    return {
        "index": int(index),
        "task": task,
        "t": None,
        "q": None,
        "qd": None,
        "tau": None,
        "status": "failed",
        "message": message,
        "iterations": 0,
        "starts_tried": 0,
        "starts_ok": 0,
        "start_t_f": [],
        "modes": [],
        "verify": None,
        "wall_time_s": float(wall_time_s),
        "solve_time_s": 0.0,
    }


def deterministic_info(record: dict[str, Any]) -> dict[str, Any]:
    """The hashed, JSON-able part of a record besides its arrays (no wall times).

    Each mode's start index and signature are in it under ``modes`` (their arrays are hashed
    with the record's arrays); a record without ``modes`` (armtraj.dataset/1) has no key."""
    info = {
        "index": record["index"],
        "task": record["task"],
        "status": record["status"],
        "message": record["message"],
        "iterations": record["iterations"],
        "starts_tried": record["starts_tried"],
        "starts_ok": record["starts_ok"],
        "start_t_f": record["start_t_f"],
        "verify": record["verify"],
    }
    if "modes" in record:
        info["modes"] = [
            {"start": m["start"], "signature": m["signature"]} for m in record["modes"]
        ]
    return info


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no spaces, non-finite numbers as null (`armtraj.io`): the same
    value always gives the same text.

    Records hash this text of their info, and the store keeps the text itself, so a record is
    checked against what was written: datasets from armtraj 0.1, whose infinite numbers were
    the strings ``"inf"`` and ``"-inf"``, read back and check exactly as they were written.
    """
    return dumps(value, canonical=True)


def record_hash(info: dict[str, Any], arrays: dict[str, np.ndarray | None]) -> str:
    """SHA-256 over the deterministic info and the solution arrays (float64, little endian).

    The mode arrays (``MODE_ARRAYS``, the record's padded rows) are hashed after the solution
    when present; armtraj.dataset/1 records have none, so their hashes are unchanged."""
    h = hashlib.sha256(canonical_json(info).encode())
    for name in ("t", "q", "qd", "tau"):
        arr = arrays.get(name)
        h.update(name.encode())
        if arr is not None:
            h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    if "n_modes" in arrays:
        for name in MODE_ARRAYS:
            h.update(name.encode())
            h.update(np.ascontiguousarray(arrays[name], dtype="<f8").tobytes())
    return h.hexdigest()


def digest(hashes: list[str]) -> str:
    """The dataset digest: SHA-256 over every record's hash in index order."""
    h = hashlib.sha256()
    for value in hashes:
        h.update(value.encode())
    return h.hexdigest()


def load_task_solver(spec: str | None = None) -> SolverFactory:
    """The solver factory named by ``spec``, ``"package.module:name"`` (None: `TaskSolver`).

    Each worker process calls it once with the job's `JobConfig` and asks the result for
    records. It must give the records `TaskSolver` gives (the dataset does not record which
    factory made it): a wrapper for instrumentation, or, in the tests, one that crashes or
    hangs on a chosen task (``tests/datagen_faults.py``).
    """
    if spec is None:
        return TaskSolver
    module_name, sep, attr = spec.partition(":")
    if not (sep and module_name and attr):
        raise InputError(f"task_solver: expected package.module:name, got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise InputError(f"task_solver: cannot import {module_name!r} ({err})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise InputError(f"task_solver: {module_name!r} has no callable {attr!r}")
    return factory
