"""Where the tasks of a job run: a local process pool (default) or a Ray cluster.

Both take task indices in order and yield finished records in completion order. Both guard
every task with a wall-time limit (``JobConfig.guard_s``, plus `RAY_START_S` on Ray) on top
of the solver's own CPU limit: a task past it is recorded as ``failed`` and its worker is
killed (local) or its Ray task is cancelled. A worker that dies is replaced and its task
retried. Each worker process builds its solver once, with the factory ``task_solver`` names
(`records.load_task_solver`; default `records.TaskSolver`).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import json
import logging
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterator
from multiprocessing.connection import wait
from typing import Any

from armtraj.datagen.records import JobConfig, failed_record, load_task_solver
from armtraj.errors import InputError
from armtraj.io import dumps

#: Thread settings for workers: one solve per core, and BLAS results independent of threading.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Attempts of one task whose worker died before it counts as ``failed``.
MAX_ATTEMPTS = 3

#: ``may_submit(index)``: whether the job can take another record now (bounds memory).
MaySubmit = Callable[[int], bool]


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for processes started inside the block, then restore them."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


#: s: a Ray task's clock starts when it is submitted, before Ray has started a worker process
#: for it and the worker has imported armtraj and built its OCP (tens of seconds on a loaded
#: machine). Without this allowance the first tasks were stopped for that, and each stop killed
#: a worker that the next task had to start again.
RAY_START_S = 120.0


def time_limit_message(job: JobConfig) -> str:
    """The same words on every backend, so a timed-out task hashes alike."""
    return f"time limit: task stopped after {job.guard_s:g} s"


def died_message() -> str:
    """The message of a task whose worker died on every attempt."""
    return f"worker died {MAX_ATTEMPTS} times"


def _worker_main(conn: Any, job_dict: dict, task_solver: str | None) -> None:
    """Local worker process: builds its solver once, then solves indices until told to stop."""
    solver = load_task_solver(task_solver)(JobConfig.from_dict(job_dict))
    while True:
        try:
            index = conn.recv()
            if index is None:
                return
            conn.send(solver.record(index))
        except (EOFError, BrokenPipeError, ConnectionResetError):
            return  # the job was stopped (even with kill -9): nothing left to report to


class _Slot:
    """One worker process and the task it is on."""

    def __init__(self, ctx: Any, job: JobConfig, task_solver: str | None):
        parent, child = ctx.Pipe()
        self.conn = parent
        self.proc = ctx.Process(
            target=_worker_main, args=(child, job.to_dict(), task_solver), daemon=True
        )
        with _environ(THREAD_ENV):  # a spawned child reads them as it loads numpy and CasADi
            self.proc.start()
        child.close()
        self.index: int | None = None
        self.since = 0.0

    def give(self, index: int) -> None:
        """Send task ``index`` to the worker and start its guard clock."""
        self.index, self.since = index, time.monotonic()
        self.conn.send(index)

    def kill(self) -> None:
        """Stop the worker at once (it may be hanging in native code)."""
        self.proc.kill()
        self.proc.join(timeout=10)
        self.conn.close()


def run_local(
    job: JobConfig,
    indices: list[int],
    workers: int,
    may_submit: MaySubmit,
    task_solver: str | None = None,
) -> Iterator[dict]:
    """Solve ``indices`` on ``workers`` spawned processes; yield records as they finish."""
    ctx = mp.get_context("spawn")  # no fork: CasADi and the parent's threads stay out
    todo = collections.deque(indices)
    attempts: collections.Counter[int] = collections.Counter()
    slots = [_Slot(ctx, job, task_solver) for _ in range(min(workers, len(indices)))]
    try:
        while todo or any(s.index is not None for s in slots):
            for slot in slots:
                if slot.index is None and todo and may_submit(todo[0]):
                    slot.give(todo.popleft())
            busy = [s for s in slots if s.index is not None]
            if not busy:  # the job holds back until a shard is written
                time.sleep(0.05)
                continue
            ready = wait([s.conn for s in busy], timeout=1.0)
            for i, slot in enumerate(slots):
                if slot.index is None:
                    continue
                index = slot.index
                if slot.conn in ready:
                    try:
                        record = slot.conn.recv()
                    except (EOFError, OSError):
                        record = None
                    if record is not None:
                        slot.index = None
                        yield record
                        continue
                    # the worker died mid-task: retry it on a fresh worker, a few times
                    code = slot.proc.exitcode
                    slot.kill()
                    slots[i] = _Slot(ctx, job, task_solver)
                    attempts[index] += 1
                    if attempts[index] < MAX_ATTEMPTS:
                        todo.appendleft(index)
                    else:
                        print(f"datagen: task {index}: worker exit code {code}", file=sys.stderr)
                        yield failed_record(
                            job, index, died_message(), time.monotonic() - slot.since
                        )
                elif time.monotonic() - slot.since > job.guard_s:
                    slot.kill()
                    slots[i] = _Slot(ctx, job, task_solver)
                    yield failed_record(job, index, time_limit_message(job), job.guard_s)
    finally:
        for slot in slots:
            if slot.proc.is_alive() and slot.index is None:
                with contextlib.suppress(OSError):
                    slot.conn.send(None)
        for slot in slots:
            slot.proc.join(timeout=2)
            if slot.proc.is_alive():
                slot.kill()


@functools.lru_cache(maxsize=4)
def _solver_for(job_json: str, task_solver: str | None) -> Any:
    """One solver per job and process (Ray reuses worker processes), like ``ocp_for``."""
    return load_task_solver(task_solver)(JobConfig.from_dict(json.loads(job_json)))


def _ray_record(job_json: str, task_solver: str | None, index: int) -> dict:
    """Ray task: the solver and its OCP are built once per worker process, then reused."""
    return _solver_for(job_json, task_solver).record(index)


def run_ray(
    job: JobConfig,
    indices: list[int],
    workers: int,
    may_submit: MaySubmit,
    address: str | None = None,
    task_solver: str | None = None,
) -> Iterator[dict]:
    """Solve ``indices`` as Ray tasks, retried on worker failure; yield records as they finish.

    A local Ray started here passes this process's environment on to its workers.
    """
    try:
        import ray  # heavy: ray (the optional extra armtraj[cluster])
    except ModuleNotFoundError:
        raise InputError("--backend ray needs Ray: pip install 'armtraj[cluster]'") from None

    env = dict(THREAD_ENV)
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env}, "log_to_driver": False}
        if address:
            ray.init(address=address, **kwargs)
        else:  # a private local Ray for this job, quiet and without a dashboard
            ray.init(
                num_cpus=workers, include_dashboard=False, logging_level=logging.ERROR, **kwargs
            )
    remote = ray.remote(num_cpus=1, max_retries=MAX_ATTEMPTS - 1)(_ray_record)
    job_json = dumps(job.to_dict(), canonical=True)
    capacity = max(1, int(ray.cluster_resources().get("CPU", workers)))
    todo = collections.deque(indices)
    inflight: dict[Any, tuple[int, float]] = {}
    try:
        while todo or inflight:
            while todo and len(inflight) < capacity and may_submit(todo[0]):
                index = todo.popleft()
                inflight[remote.remote(job_json, task_solver, index)] = (index, time.monotonic())
            if not inflight:
                time.sleep(0.05)
                continue
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
            for ref in ready:
                index, since = inflight.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as err:
                    print(f"datagen: task {index}: {type(err).__name__}", file=sys.stderr)
                    yield failed_record(job, index, died_message(), time.monotonic() - since)
            now = time.monotonic()
            for ref, (index, since) in list(inflight.items()):
                if now - since > job.guard_s + RAY_START_S:
                    ray.cancel(ref, force=True)
                    del inflight[ref]
                    yield failed_record(job, index, time_limit_message(job), job.guard_s)
    finally:
        for ref in inflight:
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()
