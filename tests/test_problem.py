"""Problem and trajectory files (DESIGN.md formats), their validation, and the core CLI."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from armtraj.arm import hera_arm, joint_positions_np
from armtraj.problem import InputError, Problem
from armtraj.trajectory import Trajectory

EXAMPLE = {
    "schema": "armtraj.problem/1",
    "arm": "hera",
    "start": [2.356, 0.0],
    "goal": [1.475, 0.6],
    "circles": [[0.05, 0.22, 0.03]],
    "body": "hera",
    "clearance": 0.005,
    "tool_speed_limit": None,
}


def _with(**changes) -> dict:
    d = copy.deepcopy(EXAMPLE)
    for key, value in changes.items():
        if value is _DROP:
            del d[key]
        else:
            d[key] = value
    return d


_DROP = object()


def _arm(**changes) -> dict:
    arm = hera_arm().to_dict()
    for key, value in changes.items():
        if value is _DROP:
            del arm[key]
        else:
            arm[key] = value
    return arm


def _run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "armtraj.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


# --- round trips -------------------------------------------------------------------------


def test_problem_round_trip_is_exact(tmp_path):
    p = Problem.from_dict(EXAMPLE)
    assert p.to_dict() == EXAMPLE  # the DESIGN.md example, key for key
    path = tmp_path / "p.json"
    p.save(path)
    assert json.loads(path.read_text()) == EXAMPLE
    assert Problem.load(path) == p


def test_problem_round_trip_custom_arm_and_body(tmp_path):
    d = _with(
        arm=_arm(gravity=9.81, joint_limits=[[-3.0, 3.0], [-2.5, 2.5]]),
        body={"poly": [1.0, 0.0, -0.05], "x_range": [-0.3, 0.1]},
        circles=[],
        tool_speed_limit=0.5,
        clearance=0.0,
    )
    p = Problem.from_dict(d)
    assert p.to_dict() == d
    p.save(tmp_path / "p.json")
    q = Problem.load(tmp_path / "p.json")
    assert q == p and q.to_dict() == d
    assert q.arm.gravity == 9.81 and q.arm.joint_limits == ((-3.0, 3.0), (-2.5, 2.5))


def test_problem_defaults():
    d = {k: EXAMPLE[k] for k in ("schema", "arm", "start", "goal")}
    p = Problem.from_dict(d)
    assert p.circles == () and p.body is not None and p.body.name == "hera"
    assert p.clearance == 0.005 and p.tool_speed_limit is None


def test_three_link_problem_round_trip():
    d = _with(arm="planar3", start=[2.356, 0.0, 0.0], goal=[1.5, 0.5, -0.3])
    assert Problem.from_dict(d).to_dict() == d


def test_trajectory_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    t = np.linspace(0, 0.3, 6)
    traj = Trajectory(
        t=t,
        q=rng.normal(size=(6, 2)),
        qd=rng.normal(size=(6, 2)),
        tau=rng.normal(size=(5, 2)),
        status="ok",
        method="exact",
        solve_time_s=0.25,
        iterations=17,
        message="fine",
        extra={"start_t_f": [0.3, None]},
    )
    path = tmp_path / "traj.json"
    traj.save(path)
    d = json.loads(path.read_text())
    assert d["schema"] == "armtraj.trajectory/1"
    assert set(d) == {
        "schema",
        "t",
        "q",
        "qd",
        "tau",
        "status",
        "method",
        "solve_time_s",
        "iterations",
        "message",
        "start_t_f",
    }
    assert len(d["t"]) == 6 and len(d["tau"]) == 5 and len(d["q"][0]) == 2
    back = Trajectory.load(path)
    for name in ("t", "q", "qd", "tau"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))  # exact floats
    assert (back.status, back.method, back.solve_time_s, back.iterations) == (
        "ok",
        "exact",
        0.25,
        17,
    )
    assert back.message == "fine" and dict(back.extra) == {"start_t_f": [0.3, None]}
    assert back.t_f == 0.3 and back.to_dict() == d


def test_failure_trajectory_round_trip(tmp_path):
    traj = Trajectory.failure(2, "infeasible", "exact", "proved: start in margin")
    traj.save(tmp_path / "f.json")
    back = Trajectory.load(tmp_path / "f.json")
    assert back.status == "infeasible" and back.message == "proved: start in margin"
    assert back.n_intervals == 0 and math.isnan(back.t_f)


# --- malformed problems ------------------------------------------------------------------

BAD_PROBLEMS = {
    "wrong schema": (_with(schema="armtraj.problem/2"), "schema"),
    "no schema": (_with(schema=_DROP), "schema"),
    "not an object": ([1, 2], "problem"),
    "unknown key": (_with(colour="red"), "unknown keys ['colour']"),
    "missing arm": (_with(arm=_DROP), "arm"),
    "missing start": (_with(start=_DROP), "start"),
    "missing goal": (_with(goal=_DROP), "goal"),
    "unknown preset": (_with(arm="kuka"), "arm"),
    "arm not object": (_with(arm=3), "arm"),
    "arm unknown key": (_with(arm=_arm(colour=1)), "arm: unknown keys ['colour']"),
    "arm missing key": (_with(arm=_arm(mass=_DROP)), "arm: missing keys ['mass']"),
    "one link": (
        _with(
            arm=_arm(
                lengths=[0.1],
                com=[0.05],
                inertia=[1e-3],
                mass=[0.1],
                torque_limit=[1.0],
                velocity_limit=[1.0],
            ),
            start=[0.0],
            goal=[1.0],
        ),
        "arm.lengths",
    ),
    "arm length mismatch": (_with(arm=_arm(mass=[0.1, 0.2, 0.3])), "arm.mass"),
    "negative torque limit": (_with(arm=_arm(torque_limit=[-1.0, 9.9])), "arm.torque_limit[0]"),
    "zero speed limit": (_with(arm=_arm(velocity_limit=[4.0, 0.0])), "arm.velocity_limit[1]"),
    "negative mass": (_with(arm=_arm(mass=[0.1, -0.2])), "arm.mass[1]"),
    "negative gravity": (_with(arm=_arm(gravity=-9.81)), "arm.gravity"),
    "nan inertia": (_with(arm=_arm(inertia=[float("nan"), 1e-3])), "arm.inertia[0]"),
    "joint limits reversed": (
        _with(arm=_arm(joint_limits=[[1.0, -1.0], [-3, 3]])),
        "arm.joint_limits[0]",
    ),
    "joint limits short": (_with(arm=_arm(joint_limits=[[-3, 3]])), "arm.joint_limits"),
    "goal outside joint limits": (_with(arm=_arm(joint_limits=[[-3, 3], [-0.5, 0.5]])), "goal[1]"),
    "start outside joint limits": (_with(arm=_arm(joint_limits=[[-2, 2], [-3, 3]])), "start[0]"),
    "start too short": (_with(start=[2.356]), "start"),
    "goal too long": (_with(goal=[1.0, 0.5, 0.1]), "goal"),
    "goal not a list": (_with(goal="up"), "goal"),
    "start nan": (_with(start=[float("nan"), 0.0]), "start[0]"),
    "goal inf": (_with(goal=[1.0, float("inf")]), "goal[1]"),
    "goal boolean": (_with(goal=[True, 0.5]), "goal[0]"),
    "circles not list": (_with(circles={"x": 1}), "circles"),
    "circle short": (_with(circles=[[0.05, 0.22]]), "circles[0]"),
    "circle nan": (_with(circles=[[0.05, float("nan"), 0.03]]), "circles[0][1]"),
    "circle inf": (_with(circles=[[0.3, 0.3, 0.01], [float("-inf"), 0.22, 0.03]]), "circles[1][0]"),
    "negative radius": (_with(circles=[[0.05, 0.22, -0.03]]), "circles[0]"),
    "zero radius": (_with(circles=[[0.05, 0.22, 0.0]]), "circles[0]"),
    "start in circle": (_with(circles=[[-0.15, 0.15, 0.02]]), "start"),
    "goal in circle": (_with(circles=[[0.0, 0.13, 0.02]]), "goal"),
    "goal in body": (_with(goal=[2.9, 0.3]), "goal"),
    "negative clearance": (_with(clearance=-0.001), "clearance"),
    "clearance string": (_with(clearance="small"), "clearance"),
    "negative tool limit": (_with(tool_speed_limit=-1.0), "tool_speed_limit"),
    "unknown body name": (_with(body="pr2"), "body"),
    "body unknown key": (_with(body={"poly": [0.0], "x_range": [0, 1], "z": 1}), "body"),
    "body missing poly": (_with(body={"x_range": [0, 1]}), "body"),
    "body empty poly": (_with(body={"poly": [], "x_range": [0, 1]}), "body.poly"),
    "body nan poly": (_with(body={"poly": [float("nan")], "x_range": [0, 1]}), "body.poly[0]"),
    "body reversed range": (_with(body={"poly": [0.0], "x_range": [1, 0]}), "body.x_range"),
    "body range short": (_with(body={"poly": [0.0], "x_range": [1]}), "body.x_range"),
}


@pytest.mark.parametrize("name", sorted(BAD_PROBLEMS))
def test_malformed_problem_is_refused_naming_the_field(name):
    d, field = BAD_PROBLEMS[name]
    with pytest.raises(InputError) as err:
        Problem.from_dict(d)
    assert field in str(err.value), str(err.value)


def test_problem_file_errors(tmp_path):
    with pytest.raises(InputError, match="problem file .*missing.json"):
        Problem.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="invalid JSON"):
        Problem.load(bad)
    # Python's json reads a bare NaN; it is still refused, naming the field.
    nan = tmp_path / "nan.json"
    nan.write_text(json.dumps(EXAMPLE).replace('"goal": [1.475, 0.6]', '"goal": [NaN, 0.6]'))
    with pytest.raises(InputError, match=r"goal\[0\]"):
        Problem.load(nan)


def test_direct_construction_is_validated_too():
    p = Problem.from_dict(EXAMPLE)
    with pytest.raises(InputError, match="goal"):
        Problem(arm=p.arm, start=p.start, goal=(1.0,))
    with pytest.raises(InputError, match=r"circles\[0\]"):
        Problem(arm=p.arm, start=p.start, goal=p.goal, circles=((0.3, 0.3, -0.01),))


def _traj_dict() -> dict:
    return Trajectory(
        np.linspace(0, 1, 3), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((2, 2))
    ).to_dict()


BAD_TRAJECTORIES = {
    "schema": lambda d: d.update(schema="armtraj.problem/1"),
    "t: missing": lambda d: d.pop("t"),
    "status: expected": lambda d: d.update(status="great"),
    "shapes": lambda d: d.update(tau=[[0.0, 0.0]]),
    "t: must increase": lambda d: d.update(t=[0.0, 0.5, 0.5]),
    "q: must be finite": lambda d: d["q"][1].__setitem__(0, float("inf")),
    "not numeric": lambda d: d.update(qd=[["a", "b"]] * 3),
}


@pytest.mark.parametrize("message", sorted(BAD_TRAJECTORIES))
def test_malformed_trajectory_is_refused(message):
    d = _traj_dict()
    BAD_TRAJECTORIES[message](d)
    with pytest.raises(InputError, match=message.split(":")[0]):
        Trajectory.from_dict(d)


# --- the CLI, as a user runs it -----------------------------------------------------------


def _write(tmp_path, name: str, d: dict):
    path = tmp_path / name
    path.write_text(json.dumps(d))
    return path


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """`armtraj solve` on the DESIGN.md example, with a figure."""
    tmp = tmp_path_factory.mktemp("solve")
    problem = _write(tmp, "p.json", EXAMPLE)
    res = _run("solve", str(problem), "-o", str(tmp / "t.json"), "--plot", str(tmp / "t.png"))
    return tmp, res


def test_cli_solve_ok(solved):
    tmp, res = solved
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["status"] == "ok" and summary["feasible"] is True
    traj = Trajectory.load(tmp / "t.json")
    assert traj.status == "ok" and traj.extra["verify"]["feasible"] is True
    assert summary["t_f"] == pytest.approx(traj.t_f)
    assert (tmp / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_verify_prints_json_and_exit_codes(solved, tmp_path):
    tmp, _ = solved
    res = _run("verify", str(tmp / "p.json"), str(tmp / "t.json"))
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["feasible"] is True and report["circle_gap"] >= 0
    # The same torques for twice as long are no longer rest-to-rest at the goal.
    d = json.loads((tmp / "t.json").read_text())
    d["t"] = [2 * t for t in d["t"]]
    slow = _write(tmp_path, "slow.json", d)
    res = _run("verify", str(tmp / "p.json"), str(slow))
    assert res.returncode == 1
    report = json.loads(res.stdout)
    assert report["feasible"] is False and "goal" in report["reason"]


def test_cli_verify_takes_a_foreign_trajectory_with_only_its_motion(solved, tmp_path):
    """Reproduces `verify` refusing a file without `method` ("method: missing", exit 2)."""
    tmp, _ = solved
    d = json.loads((tmp / "t.json").read_text())
    foreign = _write(tmp_path, "foreign.json", {k: d[k] for k in ("t", "q", "qd", "tau")})
    res = _run("verify", str(tmp / "p.json"), str(foreign))
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["feasible"] is True
    torn = _write(tmp_path, "torn.json", {k: d[k] for k in ("t", "q", "qd")})
    res = _run("verify", str(tmp / "p.json"), str(torn))
    assert res.returncode == 2 and "missing tau" in res.stderr and "Traceback" not in res.stderr


def test_cli_plot_writes_png(solved, tmp_path):
    tmp, _ = solved
    out = tmp_path / "fig" / "f.png"
    res = _run("plot", str(tmp / "p.json"), str(tmp / "t.json"), "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def test_cli_solve_infeasible_writes_status(tmp_path):
    # A circle 3 mm off link 2 at the goal: clear, but inside the planner's 5 mm clearance.
    p = joint_positions_np(hera_arm(), np.asarray(EXAMPLE["goal"]))
    along = p[2] - p[1]
    normal = np.array([-along[1], along[0]]) / np.linalg.norm(along)
    centre = 0.5 * (p[1] + p[2]) + normal * (0.01 + 0.003)
    d = _with(circles=[[*centre.tolist(), 0.01]])
    path = _write(tmp_path, "p.json", d)
    res = _run("solve", str(path), "-o", str(tmp_path / "t.json"))
    assert res.returncode == 1, res.stderr
    traj = Trajectory.load(tmp_path / "t.json")
    assert traj.status == "infeasible" and "proved" in traj.message
    assert json.loads(res.stdout)["feasible"] is False


@pytest.mark.slow
def test_cli_solve_blocked_by_circle(tmp_path):
    # A circle across link 1's sweep: the body closes the way round, so no path exists.
    d = _with(goal=[0.975, -0.5], circles=[[0.0, 0.08, 0.03]])
    path = _write(tmp_path, "p.json", d)
    res = _run("solve", str(path), "-o", str(tmp_path / "t.json"))
    assert res.returncode == 1, res.stderr
    assert Trajectory.load(tmp_path / "t.json").status in ("infeasible", "failed")


@pytest.mark.parametrize(
    "d, field",
    [
        (_with(circles=[[0.05, 0.22, -0.03]]), "circles[0]"),
        (_with(circles=[[-0.15, 0.15, 0.02]]), "start"),
    ],
)
def test_cli_bad_input_exit_2_one_line(tmp_path, d, field):
    path = _write(tmp_path, "p.json", d)
    res = _run("solve", str(path), "-o", str(tmp_path / "t.json"))
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0]
    assert not (tmp_path / "t.json").exists()


def test_cli_usage_errors_exit_2(tmp_path):
    problem = _write(tmp_path, "p.json", EXAMPLE)
    for args in (
        ("solve", str(tmp_path / "nope.json"), "-o", str(tmp_path / "t.json")),
        ("solve", str(problem), "-o", str(tmp_path / "t.json"), "--starts", "0"),
        ("verify", str(problem), str(problem)),  # a problem is not a trajectory
    ):
        res = _run(*args)
        assert res.returncode == 2, (args, res.stderr)
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = _run("solve")  # argparse usage error
    assert res.returncode == 2 and "Traceback" not in res.stderr
