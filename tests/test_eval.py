"""`armtraj eval` as a user runs it: subprocess into tmp_path, real files out."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

#: Methods of the CI-sized evaluation (add planner modes here once they exist: one line).
METHODS = "exact,exact-multistart,refine,raw,pd,rl"
#: Tasks of seed 0 of hera-reach that share one structure (one circle), so one OCP build each.
TASK_INDICES = (0, 5, 9)

#: A method for the robustness tests: no plan on most tasks, an exception on one, a dead
#: process on another, chosen by goal (the runner passes only the problem).
CUSTOM_METHODS = textwrap.dedent(
    """
    import json, os, time
    from armtraj.trajectory import Trajectory

    def _goal(problem):
        return [round(v, 9) for v in problem.goal]

    def make_faulty(options):
        faults = json.loads(os.environ["EVAL_FAULTS"])
        def run(problem):
            if _goal(problem) in faults.get("raise", []):
                raise RuntimeError("deliberate failure")
            if _goal(problem) in faults.get("exit", []):
                os._exit(7)
            return Trajectory.failure(problem.arm.n, "failed", "faulty", "no plan")
        return run

    def make_slow(options):
        def run(problem):
            time.sleep(0.4)
            return Trajectory.failure(problem.arm.n, "failed", "slow", "no plan")
        return run
    """
)


#: What the `armtraj` console script runs.
ARMTRAJ = [sys.executable, "-m", "armtraj.cli"]


def armtraj(*args: str, env: dict | None = None, cwd: Path | None = None):
    return subprocess.run(
        [*ARMTRAJ, *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=600,
    )


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory) -> tuple[Path, list[str]]:
    """One CI-sized evaluation, shared by the checks below."""
    root = tmp_path_factory.mktemp("eval")
    problems = root / "tasks"
    problems.mkdir()
    dist = get_distribution("hera-reach")
    for i in TASK_INDICES:
        dist.sample(0, i).save(problems / f"task{i}.json")
    out = root / "out"
    args = ["eval", "--problems", str(problems), "--methods", METHODS, "--starts", "2",
            "--no-paper-cases", "--out", str(out)]  # fmt: skip
    proc = armtraj(*args)
    assert proc.returncode == 0, proc.stderr
    return out, args


def test_writes_results_trajectories_problems_and_reports(evaluated):
    out, _ = evaluated
    rows = read_jsonl(out / "results.jsonl")
    methods = METHODS.split(",")
    tasks = [f"task{i}" for i in TASK_INDICES]
    assert sorted((r["method"], r["task"]) for r in rows) == sorted(
        (m, t) for m in methods for t in tasks
    )
    for r in rows:
        for key in ("task", "method", "status", "feasible", "t_f", "gap", "wall_time_s"):
            assert key in r
        assert r["wall_time_s"] > 0
        assert (out / "trajectories" / r["method"] / f"{r['task']}.json").is_file()
    for t in tasks:
        assert Problem.load(out / "problems" / f"{t}.json").circles
    # The exact solver solves these tasks: the report must show it, not just exist.
    assert all(r["feasible"] for r in rows if r["method"] == "exact-multistart")
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for section in ("Summary", "Plots", "Table 2", "Provenance"):
        assert section in md and section in html
    images = re.findall(r'<img [^>]*src="([^"]+)"', html)
    assert len(images) >= 5 and all(s.startswith("data:image/png;base64,") for s in images)
    assert "casadi" in md and "--starts 2" in md  # versions and the command


def _recompute(rows: list[dict], method: str) -> dict:
    """The summary's definitions, applied independently to results.jsonl."""
    mine = [r for r in rows if r["method"] == method]
    exact = np.median([r["wall_time_s"] for r in rows if r["method"] == "exact"])
    wall = np.array([r["wall_time_s"] for r in mine])
    gaps = np.array([r["gap"] for r in mine if r["feasible"]])
    numbers = {
        "tasks": len(mine),
        "feasible_pct": 100 * np.mean([r["feasible"] for r in mine]),
        "wall_median_s": float(np.median(wall)),
        "wall_p95_s": float(np.percentile(wall, 95)),
        "speedup": float(exact / np.median(wall)),
    }
    if len(gaps):  # a method with no feasible trajectory has no gaps (shown as a dash)
        numbers["gap_median"] = float(np.median(gaps))
        numbers["gap_p95"] = float(np.percentile(gaps, 95))
    return numbers


def test_summary_numbers_equal_results(evaluated):
    out, _ = evaluated
    rows = read_jsonl(out / "results.jsonl")
    summary = json.loads((out / "summary.json").read_text())
    by_method = {s["method"]: s for s in summary["methods"]}
    md = (out / "report.md").read_text()
    table = md.split("## Summary", 1)[1].split("\n\n", 2)[1].splitlines()
    header = [c.strip() for c in table[0].strip("|").split("|")]
    cells = {
        line.strip("|").split("|")[0].strip(): [c.strip() for c in line.strip("|").split("|")]
        for line in table[2:]
    }
    columns = {
        "tasks": ("tasks", 1),
        "feasible_pct": ("feasible %", 1),
        "wall_median_s": ("median wall (ms)", 1e3),
        "wall_p95_s": ("p95 wall (ms)", 1e3),
        "speedup": ("speed-up vs exact", 1),
        "gap_median": ("median gap (%)", 100),
        "gap_p95": ("p95 gap (%)", 100),
    }
    assert set(by_method) == set(METHODS.split(","))
    for method in by_method:
        expect = _recompute(rows, method)
        if "gap_median" not in expect:
            assert by_method[method]["gap_median"] is None
            assert by_method[method]["gap_p95"] is None
        for key, value in expect.items():
            assert math.isclose(by_method[method][key], value, rel_tol=1e-9, abs_tol=1e-12), key
            name, scale = columns[key]
            shown = float(cells[method][header.index(name)].rstrip("x"))
            # The table rounds to 4 significant digits or 0.001 (gaps in %), never more.
            assert math.isclose(shown, value * scale, rel_tol=1e-3, abs_tol=6e-4), (method, key)
    assert summary["markdown"] in md


def test_feasible_and_gap_agree_with_the_verifier(evaluated):
    out, _ = evaluated
    rows = read_jsonl(out / "results.jsonl")
    best: dict[str, float] = {}
    for r in rows:
        problem = Problem.load(out / "problems" / f"{r['task']}.json")
        traj = Trajectory.load(out / "trajectories" / r["method"] / f"{r['task']}.json")
        assert verify(problem, traj).feasible == r["feasible"], r["key"]
        if r["feasible"]:
            assert r["t_f"] == pytest.approx(traj.t_f, rel=1e-12)
            best[r["task"]] = min(best.get(r["task"], math.inf), traj.t_f)
    for r in rows:
        if r["feasible"]:
            assert r["gap"] == pytest.approx(r["t_f"] / best[r["task"]] - 1, abs=1e-12)
        else:
            assert r["gap"] is None


def test_rerun_redoes_no_pair(evaluated):
    out, args = evaluated
    before = (out / "results.jsonl").read_text()
    runs = len(read_jsonl(out / "runs.jsonl"))
    proc = armtraj(*args)
    assert proc.returncode == 0, proc.stderr
    assert "tasks to run" not in proc.stderr
    assert (out / "results.jsonl").read_text() == before
    assert len(read_jsonl(out / "runs.jsonl")) == runs  # no worker started
    proc = armtraj("eval", "--report-only", "--out", str(out))
    assert proc.returncode == 0 and proc.stdout.startswith("| method |")


def _faulty_env(tmp_path: Path, faults: dict) -> dict:
    (tmp_path / "custom_methods.py").write_text(CUSTOM_METHODS)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    env["EVAL_FAULTS"] = json.dumps(faults)
    return env


def test_a_crashing_method_records_the_failure_and_goes_on(tmp_path):
    dist = get_distribution("hera-reach")
    goal = [[round(v, 9) for v in dist.sample(3, i).goal] for i in range(4)]
    # Circle counts 0, 3, 0, 2: tasks 0, 1 and 3 are warm-up calls (one per shape), 2 is not.
    assert [len(dist.sample(3, i).circles) for i in range(4)] == [0, 3, 0, 2]
    env = _faulty_env(tmp_path, {"raise": [goal[1]], "exit": [goal[2], goal[3]]})
    out = tmp_path / "out"
    proc = armtraj("eval", "--distribution", "hera-reach", "--n", "4", "--seed", "3",
                   "--methods", "faulty=custom_methods:make_faulty", "--no-paper-cases",
                   "--out", str(out), env=env)  # fmt: skip
    assert proc.returncode == 1, proc.stderr  # crashes are results, and flagged
    assert "Traceback" not in proc.stderr
    rows = {r["task"]: r for r in read_jsonl(out / "results.jsonl")}
    assert len(rows) == 4
    errors = {t: r["error"] for t, r in rows.items()}
    assert "RuntimeError: deliberate failure" in errors["hera-reach-s3-00001"]
    assert "worker process died (exit code 7) in its timed call" in errors["hera-reach-s3-00002"]
    assert "worker process died (exit code 7) in its warm-up" in errors["hera-reach-s3-00003"]
    assert errors["hera-reach-s3-00000"] is None
    assert not any(r["feasible"] for r in rows.values())
    for t in rows:
        assert (out / "trajectories" / "faulty" / f"{t}.json").is_file()
    summary = json.loads((out / "summary.json").read_text())["methods"][0]
    assert summary["crashes"] == 3 and summary["feasible_pct"] == 0


def test_an_interrupted_eval_resumes_without_redoing_pairs(tmp_path):
    env = _faulty_env(tmp_path, {})
    out = tmp_path / "out"
    args = [*ARMTRAJ, "eval", "--distribution", "hera-reach",
            "--n", "6", "--seed", "1", "--methods", "slow=custom_methods:make_slow",
            "--no-paper-cases", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(args, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    results = out / "results.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole eval, worker included, mid-run
    proc.wait()
    first = {r["key"]: r for r in read_jsonl(results)}
    assert 2 <= len(first) < 6
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = read_jsonl(results)
    assert len(rows) == 6 and len({r["key"] for r in rows}) == 6
    for r in rows:
        if r["key"] in first:  # finished before the kill: kept, not rerun
            assert r["wall_time_s"] == first[r["key"]]["wall_time_s"]
    last_run = read_jsonl(out / "runs.jsonl")[-1]
    assert last_run["tasks"] == 6 - len(first)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--methods", "exact,nonsense"], "unknown method 'nonsense'"),
        (["--methods", "rl", "--rl-model", "nowhere"], "--rl-model: nowhere does not exist"),
        (["--methods", "exact", "--starts", "0"], "--starts"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    proc = armtraj("eval", "--distribution", "hera-reach", "--n", "2", "--seed", "0", *args,
                   "--out", str(tmp_path / "out"))  # fmt: skip
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_bad_problem_file_names_the_file(tmp_path):
    (tmp_path / "tasks").mkdir()
    (tmp_path / "tasks" / "broken.json").write_text('{"schema": "armtraj.problem/1"}')
    proc = armtraj("eval", "--problems", str(tmp_path / "tasks"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "broken.json" in proc.stderr and "arm: missing" in proc.stderr
    proc = armtraj("eval", "--distribution", "hera-reach", "--n", "2", "--out", str(tmp_path))
    assert proc.returncode == 2 and "--seed" in proc.stderr


def test_paper_table_puts_each_methods_result_beside_the_papers_row():
    """The table from result rows: ours in the case's row and method's column, an infeasible
    answer named as such, a case a method did not run as a dash."""
    from armtraj.eval.report import _paper_section, render_markdown

    rows = [
        {"group": "paper", "task": "paper-case1", "method": "exact", "feasible": True,
         "t_f": 0.22853, "wall_time_s": 1.234, "status": "ok"},
        {"group": "paper", "task": "paper-case3", "method": "exact", "feasible": False,
         "t_f": 0.4, "wall_time_s": 2.0, "status": "failed"},
    ]  # fmt: skip
    state = {"invocations": [{"config": {"paper_cases": True}}]}
    md = render_markdown(_paper_section(rows, ["exact"], state))
    lines = {line.split("|")[1].strip(): line for line in md.splitlines() if "| case " in line}
    assert "0.2282" in lines["case 1"] and "55.7482" in lines["case 1"]
    assert "0.2285" in lines["case 1"] and "1.234" in lines["case 1"]
    assert "not feasible (failed)" in lines["case 3"] and "0.4000" not in lines["case 3"]
    assert lines["case 2"].count("–") == 2 and "0.3562" in lines["case 2"]
    assert "not run in this evaluation" not in md


def _md_table(md: str, heading: str) -> list[list[str]]:
    """The body cells of the first table after ``heading`` in report.md."""
    after = md.split(heading + "\n", 1)[1].lstrip("\n")
    lines = []
    for line in after.splitlines():
        if not line.startswith("|"):
            break
        lines.append([c.strip() for c in line.strip().strip("|").split("|")])
    assert len(lines) >= 2 and set(lines[1]) == {"---"}, heading
    return lines[2:]


def test_report_shows_each_methods_tail_with_figures(evaluated):
    out, _ = evaluated
    rows = read_jsonl(out / "results.jsonl")
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    title = "The tail: the ten worst tasks per method"
    assert f"## {title}" in md and title in html
    assert "### exact-multistart: the worst gaps" not in md  # the reference has no tail
    shown = figures = 0
    for m in METHODS.split(","):
        if m == "exact-multistart":
            continue
        gapped = [r for r in rows if r["method"] == m and r["gap"] is not None]
        heading = f"### {m}: the worst gaps"
        if not gapped:
            assert heading not in md
            continue
        shown += 1
        expect = sorted(gapped, key=lambda r: (-r["gap"], r["task"]))[:10]
        table = _md_table(md, heading)
        assert 1 <= len(table) <= 10
        assert [c[0] for c in table] == [r["task"] for r in expect]
        gaps = [float(c[4]) for c in table]
        assert gaps == sorted(gaps, reverse=True)
        for cells, r in zip(table, expect, strict=True):
            assert float(cells[4]) == pytest.approx(100 * r["gap"], abs=6e-4)
            assert float(cells[2]) == pytest.approx(r["t_f"], abs=6e-5)
            assert cells[1] == str(r["n_circles"])
            figure = f"plots/tail-{m}-{r['task']}.png"
            drawn = (out / figure).is_file() and f"]({figure})" in md
            assert drawn == (r["gap"] > 0), figure  # a task at the best is not drawn
            figures += drawn
    assert shown >= 1  # exact and refine solve these tasks
    assert figures >= 1  # refine is not at the best everywhere: its tail is drawn
    assert len(list((out / "plots").glob("tail-*.png"))) == figures


def test_report_counts_which_source_answered(evaluated):
    out, _ = evaluated
    rows = read_jsonl(out / "results.jsonl")
    md = (out / "report.md").read_text()
    assert "## Which candidate source won how often" in md
    by_method = {s["method"]: s for s in json.loads((out / "summary.json").read_text())["methods"]}
    for m in ("exact", "exact-multistart"):  # not the planner: no table
        assert f"### {m}: answered by" not in md
    for m in ("refine", "raw"):
        table = _md_table(md, f"### {m}: answered by")
        counts = {c[0]: int(c[1]) for c in table}
        assert sum(counts.values()) == by_method[m]["tasks"] == len(TASK_INDICES)
        expect: dict[str, int] = {}
        for r in rows:
            if r["method"] == m:
                doc = json.loads((out / "trajectories" / m / f"{r['task']}.json").read_text())
                who = doc["answered_by"]
                if who == "candidate" and doc.get("source"):  # with the hypothesis it came from
                    who = f"candidate:{doc['source']}"
                expect[who] = expect.get(who, 0) + 1
        assert {k: v for k, v in counts.items() if v} == expect
        for c in table:
            assert float(c[2]) == pytest.approx(100 * int(c[1]) / len(TASK_INDICES), abs=0.05)


def test_report_scores_rollouts_at_the_tolerance_ladder(evaluated):
    """The PD law's rollouts at each rung: the finest rung is DESIGN.md's box, so its count is
    the verified-feasible count and its time ratio the rollouts' t_f over the reference's."""
    out, _ = evaluated
    rows = read_jsonl(out / "results.jsonl")
    md = (out / "report.md").read_text()
    table = _md_table(md, "## Rollouts at a ladder of goal tolerances")
    # the rollout methods, three rungs each; the planner and the solver have no ladder
    assert [c[0] for c in table] == ["pd"] * 3 + ["rl"] * 3
    ref = {r["task"]: r["t_f"] for r in rows if r["method"] == "exact-multistart" and r["feasible"]}
    pd = [r for r in rows if r["method"] == "pd" and r["task"] in ref]
    reached = [int(c[2].split(" / ")[0]) for c in table]
    assert reached == sorted(reached, reverse=True)  # a finer rung is met no more often
    assert table[2][2] == f"{sum(r['feasible'] for r in pd)} / {len(pd)}"
    ratios = [r["t_f"] / ref[r["task"]] for r in pd if r["feasible"]]
    if ratios:
        assert float(table[2][3]) == pytest.approx(np.median(ratios), abs=6e-4)


def test_tail_and_answer_sources_from_synthetic_rows(tmp_path):
    from armtraj.eval.metrics import SOURCES, answer_source, source_counts, worst_tasks
    from armtraj.eval.report import _sources_section, render_markdown
    from armtraj.eval.results import with_gaps
    from armtraj.planner.result import ANSWERED_BY

    rows = []
    for i in range(13):
        task = f"t{i:02d}"
        rows.append({"task": task, "method": "ref", "feasible": True, "t_f": 1.0, "n_circles": 2})
        # gaps 0.00 .. 0.12, two tasks tied at the largest, one infeasible with a huge t_f
        t_f = 1.0 + 0.01 * min(i, 11)
        rows.append({"task": task, "method": "m", "feasible": i != 5, "t_f": 9.0 if i == 5 else t_f,
                     "n_circles": 2})  # fmt: skip
    rows[1]["t_f"] = 0.5  # on t00 the method beats the reference: best is the method's
    rows = with_gaps(rows)
    tail = worst_tasks(rows, "m")
    assert len(tail) == 10
    assert [t["task"] for t in tail] == ["t11", "t12", "t10", "t09", "t08", "t07", "t06",
                                         "t04", "t03", "t02"]  # fmt: skip
    assert [t["gap"] for t in tail] == sorted((t["gap"] for t in tail), reverse=True)
    assert tail[0]["gap"] == pytest.approx(0.11) and tail[0]["best_t_f"] == 1.0
    assert worst_tasks(rows, "m", k=20)[-1]["task"] == "t00"  # gap 0, best t_f its own
    assert worst_tasks(rows, "m", k=20)[-1]["best_t_f"] == 0.5
    assert len(worst_tasks(rows, "m", k=20)) == 12  # the infeasible pair has no gap
    assert worst_tasks(rows, "ref")[0]["gap"] == pytest.approx(1.0)  # 1.0 / 0.5 - 1 on t00
    assert worst_tasks(rows, "nobody") == []

    assert SOURCES == ANSWERED_BY
    old = {"fallback": False, "method": "refined"}
    assert answer_source({**old, "answered_by": "rescue"}) == "rescue"
    given = {**old, "answered_by": "rescue", "clearance_kept": 0.0005}
    assert answer_source(given) == "rescue:clearance given way"
    won = {**old, "answered_by": "candidate", "source": "straight"}
    assert answer_source(won) == "candidate:straight"
    assert answer_source(old) == "candidate"
    assert answer_source({**old, "rescued": {"stages": {}}}) == "rescue"
    assert answer_source({"fallback": False, "method": "certificate"}) == "certificate"
    assert answer_source({"fallback": True, "method": "exact", "rescued": {}}) == "fallback"
    assert answer_source({"method": "exact"}) is None and answer_source(None) is None
    counts = source_counts(["candidate", None, "fallback", "candidate", "none"])
    assert list(counts) == list(SOURCES)
    assert counts == {"candidate": 2, "rescue": 0, "certificate": 0, "fallback": 1, "none": 2}

    # The section from trajectory files: old and new planner files, a crash, a non-planner.
    docs = {
        "planner": [{"answered_by": "candidate"}, {"fallback": True}, {"fallback": False},
                    {"status": "failed", "method": "planner"}, {"answered_by": "certificate"}],
        "exact": [{"method": "exact"}] * 5,
    }  # fmt: skip
    result_rows = []
    for m, files in docs.items():
        (tmp_path / "trajectories" / m).mkdir(parents=True)
        for i, doc in enumerate(files):
            (tmp_path / "trajectories" / m / f"t{i}.json").write_text(json.dumps(doc))
            result_rows.append({"task": f"t{i}", "method": m})
    result_rows.append({"task": "t9", "method": "planner"})  # its file is missing: none
    md = render_markdown(_sources_section(tmp_path, result_rows, ["exact", "planner"]))
    assert "### exact: answered by" not in md
    table = _md_table(md, "### planner: answered by")
    assert [(c[0], c[1], c[2]) for c in table] == [
        ("candidate", "2", "33.3"), ("rescue", "0", "0.0"), ("certificate", "1", "16.7"),
        ("fallback", "1", "16.7"), ("none", "2", "33.3"),
    ]  # fmt: skip
    assert render_markdown(_sources_section(tmp_path, result_rows, ["exact"])).strip() == ""
