"""The summary table: one row of numbers per method, from results.jsonl rows alone.

Definitions (also printed under the report's table):
- ``tasks``: pairs of the method in the summarised group; ``crashes``: pairs whose call raised.
- ``feasible_pct``: 100 * verified-feasible pairs / tasks.
- ``solved_pct``: the same over the tasks some method solved (verified) -- how often the method
  finds a feasible trajectory where one is known to exist.
- ``wall_median_s``, ``wall_p95_s``: over every pair whose call returned or raised, failures
  included (a slow failure costs as much time as a slow success). Percentiles are numpy's
  default (linear interpolation).
- ``speedup``: median wall time of ``exact`` / median wall time of the method (None without
  ``exact``).
- ``gap_median``, ``gap_p95``: t_f / best verified t_f of the task - 1, over the method's
  verified-feasible pairs (a fraction; the report shows percent).
- ``t_f_median_s``: over verified-feasible pairs.
- ``fallback_pct``: 100 * pairs that used the fallback / pairs that report one (None when the
  method has no fallback).

Beside the table, the report's tail and answer-source sections (`worst_tasks`, `answer_source`,
`source_counts`):
- the tail of a method: its verified-feasible pairs with the largest gap, largest first (ties
  by task name), at most ``TAIL_ROWS``; ``best_t_f`` is the best verified t_f of the task.
- the answer source of a planner pair: the trajectory file's ``answered_by`` (one of
  ``SOURCES``); files written before that key map ``fallback: true`` to fallback, method
  ``certificate`` to certificate, a ``rescued`` key to rescue and anything else to candidate.
  A file with neither key (a crash's failure) counts as ``none``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from armtraj.eval.methods import BASELINE

#: Summary keys in table order.
SUMMARY_KEYS = (
    "method",
    "tasks",
    "feasible_pct",
    "solved_pct",
    "wall_median_s",
    "wall_p95_s",
    "speedup",
    "gap_median",
    "gap_p95",
    "t_f_median_s",
    "fallback_pct",
    "crashes",
)


#: Tasks listed per method in the report's tail table.
TAIL_ROWS = 10

#: Who gave a planner answer, in table order (`armtraj.planner.result.ANSWERED_BY`).
SOURCES = ("candidate", "rescue", "certificate", "fallback", "none")


def _pct(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _walls(rows: Sequence[dict]) -> list[float]:
    """Wall times of the calls that returned or raised (a killed worker's call has none)."""
    return [r["wall_time_s"] for r in rows if r.get("wall_time_s") is not None]


def method_order(rows: Sequence[dict], preferred: Sequence[str] = ()) -> list[str]:
    """Methods in ``preferred`` order first, then any others in first-seen order."""
    seen = {r["method"] for r in rows}
    order = [m for m in preferred if m in seen]
    for r in rows:
        if r["method"] not in order:
            order.append(r["method"])
    return order


def summarise(rows: Sequence[dict], methods: Sequence[str] = (), group: str = "main") -> list[dict]:
    """One dict per method (keys ``SUMMARY_KEYS``) over the rows of ``group``."""
    rows = [r for r in rows if r.get("group", "main") == group]
    solved = {r["task"] for r in rows if r["feasible"]}
    by_method = {m: [r for r in rows if r["method"] == m] for m in method_order(rows, methods)}
    walls = {m: np.array(_walls(rs), float) for m, rs in by_method.items()}
    medians = {m: _pct(w, 50) for m, w in walls.items()}
    table = []
    for m, rs in by_method.items():
        wall = walls[m]
        gaps = np.array([r["gap"] for r in rs if r["feasible"] and r["gap"] is not None], float)
        t_f = np.array([r["t_f"] for r in rs if r["feasible"]], float)
        on_solved = [r for r in rs if r["task"] in solved]
        reporting = [r for r in rs if r.get("fallback") is not None]
        base = medians.get(BASELINE)
        table.append(
            {
                "method": m,
                "tasks": len(rs),
                "feasible_pct": 100.0 * sum(r["feasible"] for r in rs) / len(rs),
                "solved_pct": 100.0 * sum(r["feasible"] for r in on_solved) / len(on_solved)
                if on_solved
                else None,
                "wall_median_s": medians[m],
                "wall_p95_s": _pct(wall, 95),
                "speedup": base / medians[m] if base is not None and medians[m] else None,
                "gap_median": _pct(gaps, 50),
                "gap_p95": _pct(gaps, 95),
                "t_f_median_s": _pct(t_f, 50),
                "fallback_pct": 100.0 * sum(r["fallback"] for r in reporting) / len(reporting)
                if reporting
                else None,
                "crashes": sum(r.get("error") is not None for r in rs),
            }
        )
    return table


def worst_tasks(rows: Sequence[dict], method: str, k: int = TAIL_ROWS) -> list[dict]:
    """The method's ``k`` verified-feasible pairs with the largest gap, largest first.

    Each item: ``task``, ``n_circles``, ``t_f``, ``best_t_f`` (the best verified t_f of the
    task over every method's rows), ``gap``. Rows need ``gap`` (`armtraj.eval.results.with_gaps`).
    """
    best: dict[str, float] = {}
    for r in rows:
        if r.get("feasible") and r.get("t_f") is not None:
            best[r["task"]] = min(best.get(r["task"], np.inf), r["t_f"])
    mine = [r for r in rows if r["method"] == method and r.get("gap") is not None]
    mine.sort(key=lambda r: (-r["gap"], r["task"]))
    return [
        {
            "task": r["task"],
            "n_circles": r.get("n_circles"),
            "t_f": r["t_f"],
            "best_t_f": best.get(r["task"], r["t_f"] / (1.0 + r["gap"])),
            "gap": r["gap"],
        }
        for r in mine[: max(k, 0)]
    ]


def answer_source(doc: dict) -> str | None:
    """Who answered, from a trajectory file's JSON object; None if it is no planner answer.

    A candidate's answer names the hypothesis it came from where the file says
    (``candidate:network:0``, ``candidate:straight``, ...); a rescue planned with the
    clearance given way is ``rescue:clearance given way``."""
    if not isinstance(doc, dict):
        return None
    if doc.get("answered_by") is not None:
        who = str(doc["answered_by"])
        if who == "candidate" and doc.get("source"):
            return f"candidate:{doc['source']}"
        if who == "rescue" and doc.get("clearance_kept") is not None:
            return "rescue:clearance given way"
        return who
    if "fallback" not in doc:
        return None  # not written by the planner (another method, a crash's failure)
    if doc["fallback"]:
        return "fallback"
    if doc.get("method") == "certificate":
        return "certificate"
    if "rescued" in doc:
        return "rescue"
    return "candidate"


def source_counts(sources: Sequence[str | None]) -> dict[str, int]:
    """Count per source, every one of ``SOURCES`` in order (None counts as ``none``), then any
    unknown value in first-seen order."""
    counts = dict.fromkeys(SOURCES, 0)
    for s in sources:
        key = "none" if s is None else s
        counts[key] = counts.get(key, 0) + 1
    return counts
