"""The report of an evaluation folder: summary.json, report.md, self-contained report.html.

Everything here is computed from the folder's files (results.jsonl, runs.jsonl, eval.json,
problems/, trajectories/), so a report can be re-rendered at any time with
``armtraj eval --report-only --out DIR``. The document is built once as a list of blocks and
rendered twice, to Markdown (plots as PNG files beside it) and to HTML (plots embedded).
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from armtraj.envs.baselines import ladder_summary
from armtraj.eval.methods import BASELINE, REFERENCE
from armtraj.eval.metrics import (
    TAIL_ROWS,
    answer_source,
    method_order,
    source_counts,
    summarise,
    worst_tasks,
)
from armtraj.eval.results import (
    EVAL_FILE,
    problem_path,
    read_rows,
    read_runs,
    trajectory_path,
    with_gaps,
)
from armtraj.io import read_json, write_json
from armtraj.paper import PAPER_CASES, case_path
from armtraj.plotting import plot_paths, pyplot
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

#: Tasks drawn with every method's path.
PATH_FIGURES = 4
#: Tail tasks drawn per method (the method's path beside the reference's).
TAIL_FIGURES = 10
#: Infeasible pairs listed by name.
FAILURE_ROWS = 25

DASH = "–"


# ---------------------------------------------------------------- number formats (one place)


def fmt_pct(x: float | None) -> str:
    """A percentage with one decimal."""
    return DASH if x is None else f"{x:.1f}"


def fmt_ms(seconds: float | None) -> str:
    """Seconds as milliseconds, 4 significant digits."""
    if seconds is None:
        return DASH
    ms = seconds * 1e3
    return f"{ms:.0f}" if ms >= 1000 else f"{ms:.4g}"  # 4 significant digits, no exponent


def fmt_speedup(x: float | None) -> str:
    """A speed-up factor, ``12.3x``."""
    return DASH if x is None else f"{x:.4g}x"


def fmt_gap(gap: float | None) -> str:
    """A gap (a fraction) as percent with 3 decimals."""
    return DASH if gap is None else f"{gap * 100:.3f}"


def fmt_ratio(x: float | None) -> str:
    return DASH if x is None else f"{x:.3f}"


def fmt_s(seconds: float | None, digits: int = 4) -> str:
    """Seconds with ``digits`` decimals."""
    return DASH if seconds is None else f"{seconds:.{digits}f}"


#: Summary table: (header, summary key, formatter).
SUMMARY_COLUMNS = (
    ("method", "method", str),
    ("tasks", "tasks", str),
    ("feasible %", "feasible_pct", fmt_pct),
    ("feasible % of solved", "solved_pct", fmt_pct),
    ("median wall (ms)", "wall_median_s", fmt_ms),
    ("p95 wall (ms)", "wall_p95_s", fmt_ms),
    ("speed-up vs exact", "speedup", fmt_speedup),
    ("median gap (%)", "gap_median", fmt_gap),
    ("p95 gap (%)", "gap_p95", fmt_gap),
    ("median t_f (s)", "t_f_median_s", fmt_s),
    ("fallback %", "fallback_pct", fmt_pct),
    ("crashes", "crashes", str),
)


def summary_cells(summary: Sequence[dict]) -> tuple[list[str], list[list[str]]]:
    """Header and formatted rows of the summary table."""
    header = [c[0] for c in SUMMARY_COLUMNS]
    return header, [[fmt(row[key]) for _, key, fmt in SUMMARY_COLUMNS] for row in summary]


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table (pipes in cells escaped)."""

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    return "\n".join([line(header), line(["---"] * len(header)), *map(line, rows)])


def summary_markdown(summary: Sequence[dict]) -> str:
    """The summary table as Markdown (what the README's benchmark table is)."""
    return markdown_table(*summary_cells(summary))


# ---------------------------------------------------------------- document blocks


@dataclass(frozen=True)
class Block:
    """One piece of the report, rendered to Markdown and to HTML alike."""

    kind: str  #: "h1", "h2", "h3", "p", "table", "image", "code"
    text: str = ""  #: heading, paragraph, caption or code
    header: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    path: str = ""  #: image file, relative to the folder


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], text: str = "") -> Block:
    return Block("table", text, tuple(header), tuple(tuple(r) for r in rows))


def render_markdown(blocks: Sequence[Block]) -> str:
    """The report as Markdown, images as links to the PNG files."""
    parts = []
    for b in blocks:
        if b.kind == "h1":
            parts.append(f"# {b.text}")
        elif b.kind == "h2":
            parts.append(f"## {b.text}")
        elif b.kind == "h3":
            parts.append(f"### {b.text}")
        elif b.kind == "p":
            parts.append(b.text)
        elif b.kind == "table":
            parts.append(markdown_table(b.header, b.rows) + (f"\n\n{b.text}" if b.text else ""))
        elif b.kind == "image":
            parts.append(f"![{b.text}]({b.path})\n\n*{b.text}*")
        elif b.kind == "code":
            parts.append(f"```\n{b.text}\n```")
    return "\n\n".join(parts) + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1150px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{border-bottom:2px solid #2f80ed;padding-bottom:.2em}h2{margin-top:1.8em;color:#1b4f9c}
h3{color:#1b4f9c}table{border-collapse:collapse;margin:.8em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.3em .6em}td.num{text-align:right}td.txt{text-align:left}
th{background:#eef3fb}td:first-child,th:first-child{text-align:left}
tr:nth-child(even) td{background:#fafafa}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9em;color:#555}
pre{background:#f6f8fa;padding:.8em;overflow-x:auto;font-size:.85em}
.note{font-size:.9em;color:#444}
"""


def _inline(text: str) -> str:
    """Markdown's `code` and **bold** in paragraphs, as HTML."""
    out = html.escape(text)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", out)


_NUMERIC = re.compile(r"^[-+]?\d[\d.e+-]*x?$|^–$")


def _td(cell: str) -> str:
    """Numbers right-aligned (they compare down a column), text left-aligned."""
    cls = "num" if _NUMERIC.match(cell) else "txt"
    return f'<td class="{cls}">{html.escape(cell)}</td>'


def render_html(blocks: Sequence[Block], folder: Path) -> str:
    """The report as one self-contained HTML page (images embedded from ``folder``)."""
    parts = []
    title = next((b.text for b in blocks if b.kind == "h1"), "armtraj evaluation")
    for b in blocks:
        if b.kind in ("h1", "h2", "h3"):
            parts.append(f"<{b.kind}>{html.escape(b.text)}</{b.kind}>")
        elif b.kind == "p":
            parts.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in b.header)
            body = "".join("<tr>" + "".join(_td(c) for c in r) + "</tr>" for r in b.rows)
            note = f'<p class="note">{_inline(b.text)}</p>' if b.text else ""
            parts.append(
                f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note}"
            )
        elif b.kind == "image":
            data = base64.b64encode((folder / b.path).read_bytes()).decode("ascii")
            parts.append(
                f'<figure><img alt="{html.escape(b.text)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(b.text)}</figcaption></figure>"
            )
        elif b.kind == "code":
            parts.append(f"<pre>{html.escape(b.text)}</pre>")
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
        + "\n".join(parts)
        + "\n</body></html>\n"
    )


# ---------------------------------------------------------------- plots


def _colors(methods: Sequence[str]) -> dict[str, str]:
    cycle = pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    return {m: cycle[i % len(cycle)] for i, m in enumerate(methods)}


def plot_wall_times(rows: Sequence[dict], methods: Sequence[str], path: Path) -> Path:
    """Wall time per call and method: boxes over jittered points, log scale."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 0.7 * len(methods) + 1.6), layout="constrained")
    colors = _colors(methods)
    rng = np.random.default_rng(0)  # jitter only; fixed so the figure is reproducible
    data = []
    for i, m in enumerate(methods):
        w = np.array([r["wall_time_s"] for r in rows if r["method"] == m and r["wall_time_s"]])
        data.append(w if len(w) else np.array([np.nan]))
        if len(w):
            ax.scatter(
                w, i + rng.uniform(-0.18, 0.18, len(w)), s=8, alpha=0.45, color=colors[m], lw=0
            )
    ax.boxplot(
        data,
        positions=range(len(methods)),
        vert=False,
        widths=0.55,
        showfliers=False,
        medianprops={"color": "k"},
    )
    ax.set_yticks(range(len(methods)), methods)
    ax.set_xscale("log")
    ax.set_xlabel("wall time of one planning call (s, log scale)")
    ax.invert_yaxis()
    ax.grid(axis="x", which="both", alpha=0.3)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _gapped(rows: Sequence[dict], method: str) -> list[dict]:
    return [r for r in rows if r["method"] == method and r["gap"] is not None]


def plot_gaps(rows: Sequence[dict], methods: Sequence[str], path: Path) -> Path:
    """Share of each method's tasks feasible within a gap (an empirical CDF)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    colors = _colors(methods)
    gaps = {m: np.sort([100 * max(r["gap"], 0.0) for r in _gapped(rows, m)]) for m in methods}
    right = max([1.0] + [1.5 * g[-1] for g in gaps.values() if len(g)])
    for m, g in gaps.items():
        n_all = sum(r["method"] == m for r in rows)
        if len(g):
            # Empirical CDF over all the method's tasks: infeasible ones never reach the curve.
            x = np.concatenate([[0.0], g, [right]])
            y = np.concatenate([[0.0], np.arange(1, len(g) + 1), [len(g)]]) / n_all
            ax.step(x, y, where="post", color=colors[m], label=m)
    ax.set_xscale("symlog", linthresh=0.01)
    ax.set_xlim(0, right)
    ax.set_xlabel("gap to the best verified t_f of the task (%, linear below 0.01, log above)")
    ax.set_ylabel("share of tasks feasible within the gap")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="lower right")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_tf_vs_reference(
    rows: Sequence[dict], methods: Sequence[str], reference: str, path: Path
) -> Path:
    """Each method's t_f against the reference's (``best``: the best verified t_f)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5.5), layout="constrained")
    colors = _colors(methods)
    if reference == "best":
        ref = {}
        for r in rows:
            if r["feasible"] and r["gap"] is not None:
                ref[r["task"]] = r["t_f"] / (1 + r["gap"])
    else:
        ref = {r["task"]: r["t_f"] for r in rows if r["method"] == reference and r["feasible"]}
    for m in methods:
        if m == reference:
            continue
        pts = [
            (ref[r["task"]], r["t_f"], r["feasible"])
            for r in rows
            if r["method"] == m and r["task"] in ref and r["t_f"] is not None
        ]
        ok = np.array([(x, y) for x, y, f in pts if f]).reshape(-1, 2)
        bad = np.array([(x, y) for x, y, f in pts if not f]).reshape(-1, 2)
        ax.scatter(ok[:, 0], ok[:, 1], s=14, alpha=0.7, color=colors[m], label=f"{m} (feasible)")
        if len(bad):
            ax.scatter(
                bad[:, 0], bad[:, 1], s=22, marker="x", color=colors[m], label=f"{m} (not feasible)"
            )
    if ref:
        lo, hi = min(ref.values()), max(ref.values())
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="equal")
    ax.set_xlabel(f"reference t_f (s): {reference}")
    ax.set_ylabel("method t_f (s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_feasibility_by_circles(rows: Sequence[dict], methods: Sequence[str], path: Path) -> Path:
    """Verified-feasible share per method by the task's number of circles."""
    plt = pyplot()
    counts = sorted({r["n_circles"] for r in rows})
    fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    colors = _colors(methods)
    width = 0.8 / max(len(methods), 1)
    for i, m in enumerate(methods):
        pct = []
        for c in counts:
            sel = [r["feasible"] for r in rows if r["method"] == m and r["n_circles"] == c]
            pct.append(100 * np.mean(sel) if sel else np.nan)
        ax.bar(
            np.arange(len(counts)) + (i - (len(methods) - 1) / 2) * width,
            pct,
            width,
            color=colors[m],
            label=m,
        )
    tasks = {c: len({r["task"] for r in rows if r["n_circles"] == c}) for c in counts}
    ax.set_xticks(range(len(counts)), [f"{c}\n({tasks[c]} tasks)" for c in counts])
    ax.set_xlabel("number of circles")
    ax.set_ylabel("verified feasible (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(
        fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 1.16), ncol=len(methods), frameon=False
    )
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def pick_path_tasks(rows: Sequence[dict], k: int = PATH_FIGURES) -> list[str]:
    """Tasks worth drawing: methods disagreeing on feasibility, the largest gap, most circles."""
    tasks = sorted({r["task"] for r in rows})
    by_task = {t: [r for r in rows if r["task"] == t] for t in tasks}
    split = [t for t in tasks if len({r["feasible"] for r in by_task[t]}) > 1]
    gap = sorted(tasks, key=lambda t: -max((r["gap"] or 0.0) for r in by_task[t]))
    crowded = sorted(tasks, key=lambda t: -by_task[t][0]["n_circles"])
    picked: list[str] = []
    for t in split[:2] + gap[:1] + crowded:
        if t not in picked and len(picked) < k:
            picked.append(t)
    return picked


def plot_task_paths(out: Path, task: str, methods: Sequence[str], path: Path) -> Path:
    """Every method's tool path on one task, over its obstacles."""
    problem = Problem.load(problem_path(out, task))
    feasible = {r["method"]: r["feasible"] for r in read_rows(out) if r["task"] == task}
    trajs = []
    for m in methods:
        tp = trajectory_path(out, m, task)
        if tp.exists():
            mark = "ok" if feasible.get(m) else "NOT feasible"
            trajs.append((f"{m}, {mark}", Trajectory.load(tp)))
    return plot_paths(problem, trajs, path, title=f"task {task} ({len(problem.circles)} circles)")


# ---------------------------------------------------------------- sections


def _paper_section(rows: Sequence[dict], methods: Sequence[str], state: dict) -> list[Block]:
    blocks = [Block("h2", "The paper's Table 2 beside ours")]
    paper_rows = [r for r in rows if r.get("group") == "paper"]
    ran = any(inv["config"].get("paper_cases") for inv in state.get("invocations", []))
    missing = [k for k in sorted(PAPER_CASES) if not case_path(k).exists()]
    header = ["case", "paper t_f (s)", "paper solve (s)"]
    for m in methods:
        header += [f"{m} t_f (s)", f"{m} wall (s)"]
    table = []
    for k, case in sorted(PAPER_CASES.items()):
        cells = [f"case {k}", fmt_s(case.paper_t_f), fmt_s(case.paper_solve_time_s)]
        for m in methods:
            r = next(
                (r for r in paper_rows if r["task"] == f"paper-case{k}" and r["method"] == m), None
            )
            if r is None:
                cells += [DASH, DASH]
            else:
                shown = fmt_s(r["t_f"]) if r["feasible"] else f"not feasible ({r['status']})"
                cells += [shown, fmt_s(r["wall_time_s"], 3)]
        table.append(cells)
    notes = [
        "Paper: MATLAB/PROPT on the authors' machine; ours: the wall time of one call on the "
        "machine under Provenance. Ours use the preset's torque and speed limits (DESIGN.md)."
    ]
    if not ran:
        notes.append("The paper's cases were not run in this evaluation (`--no-paper-cases`).")
    if missing:
        names = ", ".join(f"`armtraj/scenarios/case{k}.problem.json`" for k in missing)
        notes.append(f"**Missing scenario files**: {names}; those cases could not be run.")
    blocks.append(_table(header, table, " ".join(notes)))
    return blocks


def _tail_section(
    out: Path, rows: Sequence[dict], methods: Sequence[str], plots: Path
) -> list[Block]:
    """Per method but the reference: its worst gaps as a table, each task drawn beside the
    reference's path (or, without the reference, the best path found for the task)."""
    blocks = [
        Block("h2", "The tail: the ten worst tasks per method"),
        Block(
            "p",
            f"Per method, the (up to) {TAIL_ROWS} verified-feasible tasks with the largest gap "
            "to the best verified t_f of the task, largest first; each is drawn beside the "
            f"path of `{REFERENCE}` (or, where it did not run, of the method with the best t_f), "
            "unless its gap is zero. Pairs not verified feasible have no gap: they are listed "
            "further below.",
        ),
    ]
    shown = 0
    for m in methods:
        if m == REFERENCE:
            continue
        tail = worst_tasks(rows, m)
        if not tail:
            continue
        shown += 1
        blocks.append(Block("h3", f"{m}: the worst gaps"))
        table = [
            [
                t["task"],
                str(t["n_circles"]),
                fmt_s(t["t_f"]),
                fmt_s(t["best_t_f"]),
                fmt_gap(t["gap"]),
            ]
            for t in tail
        ]
        n_gapped = len(_gapped(rows, m))
        blocks.append(
            _table(
                ["task", "circles", f"{m} t_f (s)", "best t_f (s)", "gap (%)"],
                table,
                f"{len(tail)} of the {n_gapped} verified-feasible tasks of `{m}`.",
            )
        )
        for t in [t for t in tail if t["gap"] > 0][:TAIL_FIGURES]:  # at the best: not drawn
            task = t["task"]
            if REFERENCE in methods and trajectory_path(out, REFERENCE, task).exists():
                other = REFERENCE
            else:
                best = [r for r in rows if r["task"] == task and r.get("gap") is not None]
                other = min(best, key=lambda r: r["gap"])["method"]
            drawn = [m] if other == m else [m, other]
            p = plot_task_paths(out, task, drawn, plots / f"tail-{m}-{task}.png")
            blocks.append(
                Block(
                    "image",
                    f"Task {task}: {m} (gap {fmt_gap(t['gap'])} %) beside {other}.",
                    path=str(p.relative_to(out)),
                )
            )
    if not shown:
        blocks.append(Block("p", "No method but the reference has a verified-feasible task."))
    return blocks


def trajectory_docs(out: Path, rows: Sequence[dict], method: str) -> list[tuple[dict, Any]]:
    """The method's rows, each with its trajectory file's JSON (None where it cannot be read)."""
    docs = []
    for r in rows:
        if r["method"] != method:
            continue
        try:
            doc = json.loads(trajectory_path(out, method, r["task"]).read_text())
        except (OSError, ValueError):
            doc = None
        docs.append((r, doc))
    return docs


def read_sources(out: Path, rows: Sequence[dict], method: str) -> list[str | None] | None:
    """Who answered each of the method's pairs, from its trajectory files (`answer_source`);
    None when no file of the method is a planner answer (the method is not the planner)."""
    sources = [answer_source(doc) for _, doc in trajectory_docs(out, rows, method)]
    return sources if any(s is not None for s in sources) else None


def _sources_section(out: Path, rows: Sequence[dict], methods: Sequence[str]) -> list[Block]:
    """Per planner method: how often each candidate source gave the answer."""
    tables = []
    for m in methods:
        sources = read_sources(out, rows, m)
        if sources is None:
            continue
        counts = source_counts(sources)
        n = len(sources)
        cells = [[s, str(c), fmt_pct(100.0 * c / n)] for s, c in counts.items()]
        tables.append(Block("h3", f"{m}: answered by"))
        tables.append(
            _table(
                ["answered by", "tasks", "%"],
                cells,
                f"{n} tasks of `{m}` (the trajectory files' `answered_by`, and for a candidate "
                "the hypothesis it came from, `source`: `network:K` the network's head K by "
                "score, `straight` the joint-space line; `none`: no answer, "
                "a crash included).",
            )
        )
    if not tables:
        return []
    return [
        Block("h2", "Which candidate source won how often"),
        Block(
            "p",
            "The planner answers with its first candidate, the rescue candidate (planned from "
            "a grid path; `rescue:clearance given way` where no way of that grid keeps the "
            "task's clearance and the answer keeps less, its file's `clearance_kept`), the "
            "infeasibility certificate or the exact fallback.",
        ),
        *tables,
    ]


def _ladder_section(out: Path, rows: Sequence[dict], methods: Sequence[str]) -> list[Block]:
    """Per rollout method (`rl`, `pd`): success at each rung of the tolerance ladder."""
    ref = REFERENCE if REFERENCE in methods else None
    reference: dict[str, float] = {}
    for r in rows:
        if (ref is None or r["method"] == ref) and r.get("feasible") and r.get("t_f") is not None:
            reference[r["task"]] = min(reference.get(r["task"], math.inf), r["t_f"])
    cells = []
    for m in methods:
        docs = trajectory_docs(out, rows, m)
        ladders = [doc.get("ladder_t") if isinstance(doc, dict) else None for _, doc in docs]
        exact = [reference.get(r["task"]) for r, _ in docs]
        if not ladders or all(x is None for x in ladders):
            continue
        ladder = ladder_summary([x or {} for x in ladders], exact)
        cells += [
            [
                m,
                f"{rung['q_tol']:g} rad, {rung['qd_tol']:g} rad/s",
                f"{rung['reached']} / {rung['of']}",
                "n/a"
                if rung["median_t_over_exact"] is None
                else f"{rung['median_t_over_exact']:.3f}",
            ]
            for rung in ladder
        ]
    if not cells:
        return []
    against = f"`{ref}`" if ref else "the best verified t_f of any method"
    return [
        Block("h2", "Rollouts at a ladder of goal tolerances"),
        _table(
            ["method", "goal tolerance", "reached", "median time / optimum"],
            cells,
            "A rollout reaches a rung when it is first within the rung's goal tolerance and "
            "speed tolerance without a violation before; the finest rung is DESIGN.md's. "
            f"Counted over the tasks {against} solved; time over its t_f.",
        ),
    ]


def _runs_section(runs: Sequence[dict], methods: Sequence[str]) -> list[Block]:
    rows = []
    for m in methods:
        mine = [r for r in runs if r["method"] == m]
        if not mine:
            continue
        setup = sum(r.get("setup_s", 0.0) for r in mine)
        warm = sum(r.get("warmup_s", 0.0) for r in mine)
        n_warm = sum(len(r.get("warmup_tasks", [])) for r in mine)
        errors = "; ".join(r["setup_error"] for r in mine if r.get("setup_error"))
        rows.append([m, str(len(mine)), f"{setup:.2f}", f"{warm:.2f}", str(n_warm), errors or DASH])
    return [
        Block("h2", "Setup and warm-up (excluded from the timings)"),
        _table(
            ["method", "worker runs", "setup (s)", "warm-up (s)", "warm-up calls", "setup errors"],
            rows,
            "Each method runs in a process of its own: setup builds the solver or loads the "
            "model once; warm-up calls the method once per problem shape (arm, circle count, "
            "body) before the timed calls.",
        ),
    ]


def _failures_section(rows: Sequence[dict]) -> list[Block]:
    bad = [r for r in rows if not r["feasible"]]
    shown = [
        [
            r["task"],
            r["method"],
            r["status"],
            str(r["n_circles"]),
            (r.get("error") or r.get("verify_reason") or "")[:160],
        ]
        for r in bad[:FAILURE_ROWS]
    ]
    text = f"{len(bad)} pairs not verified feasible"
    if len(bad) > FAILURE_ROWS:
        text += f" (first {FAILURE_ROWS} shown; all are in results.jsonl)"
    if not bad:
        return [Block("h2", "Pairs not verified feasible"), Block("p", "None.")]
    return [
        Block("h2", "Pairs not verified feasible"),
        _table(["task", "method", "status", "circles", "why"], shown, text + "."),
    ]


def _provenance_section(state: dict) -> list[Block]:
    invs = state.get("invocations", [])
    if not invs:
        return []
    last = invs[-1]
    cfg = last["config"]
    if cfg.get("distribution") is not None:
        tasks = f"distribution `{cfg['distribution']}`, n = {cfg['n']}, seed = {cfg['seed']}"
    else:
        tasks = f"problem files in `{cfg['problems_dir']}`"
    opts = cfg["options"]
    lines = [
        ["command", last["command"]],
        ["tasks", tasks.replace("`", "")],
        [
            "method options",
            f"starts = {opts['starts']}, model = {opts['model'] or 'shipped'}, "
            f"rl-model = {opts['rl_model'] or 'shipped'}",
        ],
        ["date (UTC)", last["date"]],
        ["code revision", last.get("git") or "unknown"],
        ["versions", ", ".join(f"{k} {v}" for k, v in last["versions"].items() if v)],
        [
            "machine",
            f"{last['machine']['cpu']}; {last['machine']['cpu_count']} CPUs "
            f"({last['machine']['affinity']} usable); {last['machine']['platform']}; "
            f"load average at start {last['machine'].get('load_1min', DASH)}",
        ],
    ]
    blocks = [Block("h2", "Provenance"), _table(["", "latest invocation"], lines)]
    if len(invs) > 1:
        blocks.append(
            Block(
                "p",
                f"This folder was written by {len(invs)} invocations "
                "(resumed or extended); each one's command and date:",
            )
        )
        blocks.append(Block("code", "\n".join(f"{i['date']}  {i['command']}" for i in invs)))
    return blocks


def build_blocks(out: Path, rows: list[dict], state: dict, summary: list[dict]) -> list[Block]:
    """The whole report as blocks (its plots are written into ``out/plots``)."""
    plots = out / "plots"
    plots.mkdir(exist_ok=True)
    methods = method_order(rows, state.get("methods", []))
    main = [r for r in rows if r.get("group", "main") == "main"]
    main_methods = method_order(main, methods)
    n_tasks = len({r["task"] for r in main})
    reference = REFERENCE if REFERENCE in main_methods else "best"
    blocks = [
        Block("h1", "armtraj evaluation"),
        Block(
            "p",
            f"{n_tasks} tasks, {len(main_methods)} methods: {', '.join(main_methods)}. "
            "Every trajectory is checked by the reference verifier (`armtraj.verify`) "
            "on what was stored, never by the method's own claim. Gaps are to the best "
            "verified t_f any method found for the task.",
        ),
        Block("h2", "Summary"),
        _table(
            *summary_cells(summary),
            text="Wall time: the call that returns the trajectory, in one process per "
            f"method, after warm-up. Speed-up: median `{BASELINE}` wall / median "
            "method wall. Gaps over verified-feasible pairs. 'feasible % of solved': "
            "over the tasks some method solved. Definitions: `armtraj.eval.metrics`.",
        ),
    ]
    if main:
        figures = [
            (
                plot_wall_times(main, main_methods, plots / "wall_time.png"),
                "Wall time per call, per method (log scale; box: quartiles, points: tasks).",
            ),
            (
                plot_gaps(main, main_methods, plots / "gap.png"),
                "Gap distribution: fraction of tasks solved within a given gap of the best t_f.",
            ),
            (
                plot_tf_vs_reference(main, main_methods, reference, plots / "t_f_vs_reference.png"),
                f"t_f of each method against the reference ({reference}); x: not verified feasible",
            ),
            (
                plot_feasibility_by_circles(main, main_methods, plots / "feasible_by_circles.png"),
                "Verified-feasible share by number of circles in the task.",
            ),
        ]
        blocks.append(Block("h2", "Plots"))
        blocks += [Block("image", cap, path=str(p.relative_to(out))) for p, cap in figures]
        blocks += _tail_section(out, main, main_methods, plots)
        blocks += _sources_section(out, main, main_methods)
        blocks += _ladder_section(out, main, main_methods)
        blocks.append(Block("h2", "Tasks drawn with every method's tool path"))
        for task in pick_path_tasks(main):
            p = plot_task_paths(out, task, main_methods, plots / f"paths-{task}.png")
            blocks.append(
                Block(
                    "image",
                    f"Task {task}: tool paths over the obstacles.",
                    path=str(p.relative_to(out)),
                )
            )
    blocks += _paper_section(rows, methods, state)
    blocks += _failures_section(main)
    blocks += _runs_section(read_runs(out), methods)
    blocks += _provenance_section(state)
    return blocks


def write_report(out: str | Path) -> list[dict]:
    """Write summary.json, report.md and report.html for the folder; returns the summary."""
    out = Path(out)
    rows = with_gaps(read_rows(out))  # in memory: safe beside a run still appending
    state_path = out / EVAL_FILE
    state = read_json(state_path, "evaluation state") if state_path.exists() else {}
    methods = method_order(rows, state.get("methods", []))
    summary = summarise(rows, methods, group="main")
    n_tasks = len({r["task"] for r in rows if r.get("group", "main") == "main"})
    doc = {
        "schema": "armtraj.eval-summary/1",
        "group": "main",
        "tasks": n_tasks,
        "baseline": BASELINE,
        "methods": summary,
        "markdown": summary_markdown(summary),
    }
    write_json(out / "summary.json", doc)
    blocks = build_blocks(out, rows, state, summary)
    (out / "report.md").write_text(render_markdown(blocks))
    (out / "report.html").write_text(render_html(blocks, out))
    return summary
