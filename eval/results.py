"""The evaluation folder's files: results.jsonl rows, trajectories, problems, runs.jsonl.

``results.jsonl`` is append-only while an evaluation runs: one JSON line per (task, method)
pair, keyed by ``key = "<method>/<task>"``. A later line with the same key replaces an
earlier one; a torn last line (the process was killed mid-write) is ignored. When every
method has run, the gaps are computed over all pairs and the file is rewritten once,
atomically, in a stable order.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

RESULTS = "results.jsonl"
RUNS = "runs.jsonl"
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
    return f"{method}/{task}"


def trajectory_path(out: Path, method: str, task: str) -> Path:
    return out / "trajectories" / method / f"{task}.json"


def problem_path(out: Path, task: str) -> Path:
    return out / "problems" / f"{task}.json"


def finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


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
    with open(out / name, "a") as f:
        for row in rows:
            f.write(json.dumps(row, allow_nan=False) + "\n")
            f.flush()


def read_rows(out: Path, name: str = RESULTS) -> list[dict]:
    """All complete rows, the last one per key winning, in first-seen order."""
    path = out / name
    if not path.exists():
        return []
    rows: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line torn by an interruption; its pair is simply redone
        if isinstance(row, dict) and "key" in row:
            rows[row["key"]] = row
    return list(rows.values())


def read_runs(out: Path) -> list[dict]:
    """Every worker run recorded (setup and warm-up times), oldest first."""
    path = out / RUNS
    if not path.exists():
        return []
    runs = []
    for line in path.read_text().splitlines():
        try:
            runs.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return runs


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
            f.write(json.dumps(row, allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out / name)
