"""The evaluation folder's files: results.jsonl rows, trajectories, problems, runs.jsonl.

``results.jsonl`` is append-only while an evaluation runs: one JSON line per (task, method)
pair, keyed by ``key = "<method>/<task>"``. A later line with the same key replaces an
earlier one; a line torn by a killed process is ignored, wherever it is (a resumed run
appends after it, so it need not stay the last line: `armtraj.io.read_jsonl`, which refuses
a bad line before the last, does not fit here). When every method has run, the gaps are
computed over all pairs and the file is rewritten once, atomically, in a stable order.
Numbers JSON cannot hold are written as null (`armtraj.io`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from armtraj.io import append_jsonl, dumps

RESULTS = "results.jsonl"
RUNS = "runs.jsonl"
#: Methods in report order and every invocation's config and provenance.
EVAL_FILE = "eval.json"
#: Row keys, in the order they are written.
ROW_KEYS = (
    "key",
    "task",
    "method",
    "group",
    "status",
    "feasible",
    "t_f",
    "gap",
    "wall_time_s",
    "iterations",
    "fallback",
    "n_circles",
    "traj_method",
    "solve_time_s",
    "verify_reason",
    "message",
    "error",
    "stages",
)


def pair_key(method: str, task: str) -> str:
    """The results key of a (method, task) pair."""
    return f"{method}/{task}"


def trajectory_path(out: Path, method: str, task: str) -> Path:
    """Where a pair's trajectory is stored."""
    return out / "trajectories" / method / f"{task}.json"


def problem_path(out: Path, task: str) -> Path:
    """Where a task's problem is stored."""
    return out / "problems" / f"{task}.json"


def make_row(**fields: Any) -> dict:
    """A results row with every key of ``ROW_KEYS`` (missing ones are None)."""
    unknown = set(fields) - set(ROW_KEYS)
    if unknown:
        raise KeyError(f"unknown result keys {sorted(unknown)}")
    row = {k: fields.get(k) for k in ROW_KEYS}
    row["key"] = pair_key(row["method"], row["task"])
    return row


def append_rows(out: Path, rows: Iterable[dict], name: str = RESULTS) -> None:
    """Append rows as JSON lines; each line is flushed so a crash loses at most the current one."""
    for row in rows:
        append_jsonl(out / name, row)


def _lines(path: Path) -> Iterator[Any]:
    """The JSON value of every whole line of ``path`` (none if it does not exist)."""
    if not path.exists():
        return
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            yield json.loads(line)
        except json.JSONDecodeError:
            continue  # a line torn by an interruption; its pair is simply redone


def read_rows(out: Path, name: str = RESULTS) -> list[dict]:
    """All complete rows, the last one per key winning, in first-seen order."""
    rows: dict[str, dict] = {}
    for row in _lines(out / name):
        if isinstance(row, dict) and "key" in row:
            rows[row["key"]] = row
    return list(rows.values())


def read_runs(out: Path) -> list[dict]:
    """Every worker run recorded (setup and warm-up times), oldest first."""
    return list(_lines(out / RUNS))


def with_gaps(rows: list[dict]) -> list[dict]:
    """Rows with ``gap`` = t_f / best - 1, best over every method's verified t_f for the task."""
    best: dict[str, float] = {}
    for row in rows:
        if row.get("feasible") and row.get("t_f") is not None:
            best[row["task"]] = min(best.get(row["task"], math.inf), row["t_f"])
    out = []
    for row in rows:
        row = dict(row)
        ok = row.get("feasible") and row.get("t_f") is not None
        row["gap"] = row["t_f"] / best[row["task"]] - 1.0 if ok else None
        out.append(row)
    return out


def rewrite_rows(out: Path, rows: list[dict], name: str = RESULTS) -> None:
    """Replace the file with ``rows`` atomically (a crash leaves the old file or the new one)."""
    tmp = out / f".{name}.tmp"
    with open(tmp, "w") as f:
        for row in rows:
            f.write(dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out / name)
