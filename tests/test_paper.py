"""`armtraj reproduce-paper`: the paper's Table 2 reproduced, run as a user runs it."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from armtraj.paper import PAPER_CASES, load_case
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

ROW_KEYS = {"case", "paper_t_f", "t_f", "paper_solve_time_s", "solve_time_s", "feasible"}


def test_shipped_scenarios_match_table2():
    for case, ref in PAPER_CASES.items():
        problem = load_case(case)
        assert problem.arm.name == "hera" and problem.body is not None
        assert problem.start == ref.start and problem.goal == ref.goal
    assert len(load_case(1).circles) == 1  # Fig. 4 shows one object
    assert len(load_case(2).circles) == 1 and len(load_case(3).circles) == 1
    assert len(load_case(4).circles) == 2  # "two round objects to evade"


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = subprocess.run(
        [sys.executable, "-m", "armtraj.cli", "reproduce-paper", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    return out, res


def test_reproduce_paper_files(reproduced):
    out, res = reproduced
    assert res.returncode == 0, res.stderr
    rows = json.loads((out / "table.json").read_text())
    assert [r["case"] for r in rows] == [1, 2, 3, 4]
    assert [json.loads(line)["case"] for line in res.stdout.splitlines()] == [1, 2, 3, 4]
    table_md = (out / "table.md").read_text()
    for row in rows:
        k = row["case"]
        assert set(row) >= ROW_KEYS
        assert row["paper_t_f"] == PAPER_CASES[k].paper_t_f
        assert row["paper_solve_time_s"] == PAPER_CASES[k].paper_solve_time_s
        assert Problem.load(out / f"case{k}.problem.json") == load_case(k)
        traj = Trajectory.load(out / f"case{k}.json")
        assert traj.status == "ok" and traj.t_f == pytest.approx(row["t_f"])
        assert traj.extra["verify"]["feasible"] is True
        assert (out / f"case{k}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"| {k} |" in table_md


def test_reproduce_paper_targets(reproduced):
    out, _ = reproduced
    for row in json.loads((out / "table.json").read_text()):
        ref = PAPER_CASES[row["case"]]
        assert row["feasible"] is True, row
        assert abs(row["t_f"] / ref.paper_t_f - 1) <= ref.tolerance, row
        # The paper took 36-106 s per case; how fast we are is the benchmark's to say
        # (`bench/reconstruct_paper.py`), not a unit test's: a loaded machine took 8 s here.
        assert 0 < row["solve_time_s"] < math.inf, row


@pytest.mark.parametrize(
    "case",
    [
        2,
        3,
        4,
    ],
)
def test_obstacles_of_cases_2_to_4_are_active(reproduced, case):
    """Each circle of cases 2-4 lengthens the motion: t_f drops when it is removed."""
    from armtraj.ocp.exact import solve

    out, _ = reproduced
    rows = {r["case"]: r for r in json.loads((out / "table.json").read_text())}
    problem = load_case(case)
    for i in range(len(problem.circles)):
        d = problem.to_dict()
        del d["circles"][i]
        without = solve(Problem.from_dict(d), starts=4)
        assert without.status == "ok"
        assert rows[case]["t_f"] > without.t_f * 1.001, (case, i, without.t_f)


def test_case1_object_is_not_in_the_way(reproduced):
    from armtraj.ocp.exact import solve

    out, _ = reproduced
    rows = {r["case"]: r for r in json.loads((out / "table.json").read_text())}
    d = load_case(1).to_dict()
    d["circles"] = []
    assert solve(Problem.from_dict(d), starts=4).t_f == pytest.approx(rows[1]["t_f"], rel=1e-4)
