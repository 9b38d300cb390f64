"""The reference verifier: feasible trajectories pass, violations between knots are caught.

Most trajectories here are built without the OCP: three long intervals of constant torque on
the HERA arm, the last one's torque solved so that the arm ends at rest. Their speeds, joint
angles and link positions peak between knots, which is what the tests exploit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from armtraj.arm import hera_arm, joint_positions_np
from armtraj.check.verifier import (
    GOAL_Q_TOL,
    GOAL_QD_TOL,
    SPEED_RTOL,
    TORQUE_RTOL,
    VerifyConfig,
    simulate,
    verify,
)
from armtraj.geometry import Body, body_gaps, circle_gaps
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

START = (2.356, 0.0)
DURATION = 0.2  # s per interval: long, so the state bends a lot within one
TORQUES = ((0.087, 0.061), (-0.071, -0.056))  # first two intervals (N m)


@dataclass(frozen=True)
class Swing:
    """A rest-to-rest motion under piecewise-constant torque and its dense simulation."""

    t: np.ndarray  #: knot times
    tau: np.ndarray  #: torques per interval
    knots: np.ndarray  #: states at the knots, (N+1) x 2n
    dense_t: np.ndarray  #: verifier grid times
    dense: np.ndarray  #: states on the verifier grid


def _arm_dict(**override) -> dict:
    arm = hera_arm().to_dict()
    arm.update(torque_limit=[0.2, 0.2], velocity_limit=[10.0, 20.0])
    arm.update(override)
    return arm


def _problem(goal, arm: dict | None = None, **kw) -> Problem:
    d = {
        "schema": "armtraj.problem/1",
        "arm": arm or _arm_dict(),
        "start": list(START),
        "goal": [float(g) for g in goal],
        "circles": [],
        "body": None,
        "clearance": 0.0,
    }
    d.update(kw)
    return Problem.from_dict(d)


def _flow(x0: np.ndarray, tau: np.ndarray, duration: float) -> np.ndarray:
    model = hera_arm().model
    sol = solve_ivp(
        lambda _t, x: model.rhs(x, tau),
        (0, duration),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    )
    return sol.y[:, -1]


@pytest.fixture(scope="module")
def swing() -> Swing:
    x = np.array([*START, 0.0, 0.0])
    knots = [x]
    for tau in TORQUES:
        x = _flow(x, np.asarray(tau), DURATION)
        knots.append(x)
    # The braking torque that brings both joints to rest at the end of the third interval.
    brake = fsolve(lambda tau: _flow(knots[-1], tau, DURATION)[2:], np.zeros(2), xtol=1e-13)
    knots.append(_flow(knots[-1], brake, DURATION))
    tau = np.array([*TORQUES, brake])
    t = DURATION * np.arange(4)
    assert np.abs(knots[-1][2:]).max() < 1e-9  # construction: ends at rest
    traj = _traj(t, np.array(knots), tau)
    dense_t, dense = simulate(_problem(knots[-1][:2]), traj)
    return Swing(t, tau, np.array(knots), dense_t, dense)


def _traj(t, knots, tau) -> Trajectory:
    return Trajectory(t=t, q=knots[:, :2], qd=knots[:, 2:], tau=tau, method="test")


def _swing_traj(s: Swing, tau: np.ndarray | None = None) -> Trajectory:
    return _traj(s.t, s.knots, s.tau if tau is None else tau)


def _goal(s: Swing) -> np.ndarray:
    return s.knots[-1, :2]


def _interior(s: Swing) -> np.ndarray:
    """Dense samples strictly between knots."""
    return ~np.isin(np.round(s.dense_t, 12), np.round(s.t, 12))


def test_loose_limits_pass_and_report_fields(swing):
    report = verify(_problem(_goal(swing)), _swing_traj(swing))
    assert report.feasible, report.reason
    assert report.reason == ""
    d = report.to_dict()
    assert set(d) == {
        "feasible",
        "reason",
        "t_f",
        "torque_ratio",
        "speed_ratio",
        "tool_speed_ratio",
        "circle_gap",
        "body_gap",
        "joint_limit_gap",
        "goal_q_error",
        "goal_qd_error",
    }
    assert d["t_f"] == pytest.approx(3 * DURATION)
    # No circles, body, joint limits or tool limit: those fields are None, not made-up numbers.
    assert d["circle_gap"] is None and d["body_gap"] is None
    assert d["joint_limit_gap"] is None and d["tool_speed_ratio"] is None
    assert d["torque_ratio"] == pytest.approx(np.abs(swing.tau).max() / 0.2)
    assert d["speed_ratio"] == pytest.approx((np.abs(swing.dense[:, 2:]) / [10, 20]).max())
    assert d["goal_q_error"] < 1e-9 and d["goal_qd_error"] < 1e-9


def test_verifier_ignores_the_files_states(swing):
    # The verifier simulates from the problem's start; states written in the file are not trusted.
    traj = _swing_traj(swing)
    traj.q = traj.q * 0 + np.asarray(START)
    traj.qd = traj.qd * 0
    assert verify(_problem(_goal(swing)), traj).feasible


def test_speed_bulge_between_knots_is_rejected(swing):
    speed = np.abs(swing.dense[:, 2])
    at_knots = np.abs(swing.knots[:, 2]).max()
    between = speed[_interior(swing)].max()
    assert between > 1.05 * at_knots  # construction: joint 1's speed bulges between knots
    limit = float(np.sqrt(at_knots * between))
    problem = _problem(_goal(swing), _arm_dict(velocity_limit=[limit, 20.0]))
    assert np.all(np.abs(swing.knots[:, 2]) <= limit)  # feasible at every knot
    report = verify(problem, _swing_traj(swing))
    assert not report.feasible
    assert report.reason.startswith("joint speed") and ";" not in report.reason
    assert report.speed_ratio == pytest.approx(between / limit, rel=1e-6)


def test_speed_tolerance_is_relative_1e_3(swing):
    peak = np.abs(swing.dense[:, 2]).max()
    inside = _problem(_goal(swing), _arm_dict(velocity_limit=[peak / (1 + 0.5 * SPEED_RTOL), 20]))
    outside = _problem(_goal(swing), _arm_dict(velocity_limit=[peak / (1 + 2 * SPEED_RTOL), 20]))
    assert verify(inside, _swing_traj(swing)).feasible
    assert not verify(outside, _swing_traj(swing)).feasible


def test_torque_tolerance_is_relative_1e_6(swing):
    peak = np.abs(swing.tau[:, 0]).max()
    inside = _arm_dict(torque_limit=[peak / (1 + 0.5 * TORQUE_RTOL), 0.2])
    outside = _arm_dict(torque_limit=[peak / (1 + 3 * TORQUE_RTOL), 0.2])
    assert verify(_problem(_goal(swing), inside), _swing_traj(swing)).feasible
    report = verify(_problem(_goal(swing), outside), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("torque")


def test_tool_speed_limit(swing):
    from armtraj.arm import tool_velocity_np

    v = tool_velocity_np(hera_arm(), swing.dense[:, :2], swing.dense[:, 2:])
    peak = float(np.linalg.norm(v, axis=-1).max())
    ok = verify(_problem(_goal(swing), tool_speed_limit=peak * 1.01), _swing_traj(swing))
    assert ok.feasible and ok.tool_speed_ratio == pytest.approx(1 / 1.01, rel=1e-6)
    report = verify(_problem(_goal(swing), tool_speed_limit=peak * 0.99), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("tool speed")


def test_joint_limit_crossed_between_knots_is_rejected(swing):
    q1 = swing.dense[:, 0]
    at_knots = swing.knots[:, 0].min()
    between = q1[_interior(swing)].min()
    assert between < at_knots - 1e-3  # construction: joint 1 dips below its knot values
    lo = 0.5 * (at_knots + between)
    arm = _arm_dict(joint_limits=[[lo, 3.0], [-3.0, 3.0]])
    report = verify(_problem(_goal(swing), arm), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("joint limit")
    assert report.joint_limit_gap == pytest.approx(between - lo, abs=1e-9)


def test_circle_swept_through_between_knots_is_rejected(swing):
    arm = hera_arm()
    tool = joint_positions_np(arm, swing.dense[:, :2])[:, -1]
    # Centre the circle on the tool where it is farthest from every knot pose.
    points = np.concatenate([tool, np.zeros((len(tool), 1))], axis=1)
    dist = circle_gaps(arm, swing.knots[:, :2], points).min(axis=(0, 1))
    dist[~_interior(swing)] = 0
    k = int(np.argmax(dist))
    r = 0.5 * dist[k]
    circle = np.array([[*tool[k], r]])
    assert r > 0.003 and circle_gaps(arm, swing.knots[:, :2], circle).min() > 0.003
    problem = _problem(_goal(swing), circles=circle.tolist())
    report = verify(problem, _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("circle penetration")
    assert report.circle_gap == pytest.approx(-r, abs=1e-9)  # the tool passes its centre


def test_body_touched_between_knots_is_rejected(swing):
    arm = hera_arm()
    tool = joint_positions_np(arm, swing.dense[:, :2])[:, -1]
    # A narrow shelf 2 mm above the tool at some instant between knots, placed where every
    # knot pose stays clear of it (the tool comes back up or moves on before the next knot).
    best = None
    for k in np.flatnonzero(_interior(swing)):
        x, y = tool[k]
        shelf = Body(poly=(float(y + 0.002),), x_range=(float(x - 0.001), float(x + 0.001)))
        margin = body_gaps(arm, swing.knots[:, :2], shelf).min()
        if best is None or margin > best[0]:
            best = (margin, shelf)
    margin, shelf = best
    assert margin > 0.002  # construction: clear at every knot
    body = {"poly": list(shelf.poly), "x_range": list(shelf.x_range)}
    problem = _problem(_goal(swing), body=body)
    report = verify(problem, _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("body penetration")
    assert report.body_gap <= -0.002 + 1e-9  # at least as deep as under the chosen instant


def test_goal_tolerances(swing):
    goal = _goal(swing)
    near = goal + [0.5 * GOAL_Q_TOL, 0.0]
    far = goal + [2 * GOAL_Q_TOL, 0.0]
    assert verify(_problem(near), _swing_traj(swing)).feasible
    report = verify(_problem(far), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("goal position")


def test_final_speed_tolerance(swing):
    # Perturb the braking torque: the end speed grows linearly with the perturbation.
    def end_speed(delta: float) -> tuple[Trajectory, float]:
        tau = swing.tau.copy()
        tau[-1, 0] += delta
        traj = _swing_traj(swing, tau)
        _, dense = simulate(_problem(_goal(swing)), traj)
        return traj, float(np.abs(dense[-1, 2:]).max()), dense[-1, :2]

    _, unit, _ = end_speed(1e-4)
    for factor, ok in ((0.5, True), (2.0, False)):
        traj, speed, q_end = end_speed(1e-4 * factor * GOAL_QD_TOL / unit)
        assert speed == pytest.approx(factor * GOAL_QD_TOL, rel=0.05)
        report = verify(_problem(q_end), traj)
        assert report.feasible is ok, report.reason
        if not ok:
            assert report.reason.startswith("goal speed")


def test_structural_problems_are_reported_not_raised(swing):
    problem = _problem(_goal(swing))
    empty = Trajectory.failure(2, "infeasible", "exact", "proved: nothing")
    report = verify(problem, empty)
    assert not report.feasible and "no trajectory" in report.reason
    bad = _swing_traj(swing, swing.tau * np.nan)
    assert not verify(problem, bad).feasible


def test_config_enforces_design_minimums():
    with pytest.raises(ValueError, match="rtol"):
        VerifyConfig(rtol=1e-6)
    with pytest.raises(ValueError, match="points_per_interval"):
        VerifyConfig(points_per_interval=5)


def test_solved_trajectory_passes():
    from armtraj.ocp.exact import solve

    problem = Problem.from_dict(
        {
            "schema": "armtraj.problem/1",
            "arm": "hera",
            "start": [2.356, 0.0],
            "goal": [1.475, 0.6],
            "circles": [],
            "body": "hera",
        }
    )
    traj = solve(problem)
    report = verify(problem, traj)
    assert traj.status == "ok" and report.feasible, report.reason
    assert 0.99 < report.speed_ratio <= 1 + SPEED_RTOL  # minimum time rides the speed limit
    assert report.body_gap >= 0


def test_profile_bound_over_a_span_is_an_upper_bound_and_tight():
    # The fast check culls links by the profile's maximum under them: it must never be below
    # the true maximum, and on short spans it should be close to it.
    from armtraj.geometry import hera_body

    body = hera_body()
    lo, hi = body.x_range
    rng = np.random.default_rng(0)
    x0 = rng.uniform(lo, hi, 500)
    x1 = np.minimum(x0 + rng.exponential(0.03, 500), hi)
    bound = body.max_height_between(x0, x1)
    for a, b, bd in zip(x0, x1, bound, strict=True):
        true_max = body.height(np.linspace(a, b, 400)).max()
        assert true_max <= bd + 1e-15
        assert bd - true_max < 0.002
    assert body.max_height_between(np.array([lo]), np.array([hi]))[0] == body.max_height()
    assert body.max_height() >= body.height(np.linspace(lo, hi, 10001)).max()
