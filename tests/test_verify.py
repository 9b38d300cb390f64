"""The reference verifier: feasible trajectories pass, violations between knots are caught,
and so are violations between the verifier's own grid samples (its proof between them).

Most trajectories here are built without the OCP: three long intervals of constant torque on
the HERA arm, the last one's torque solved so that the arm ends at rest. Their speeds, joint
angles and link positions peak between knots, which is what the tests exploit. A 40 times
finer simulation of the same motion stands in for the truth between grid samples.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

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
from armtraj.errors import InputError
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
    fine_t: np.ndarray  #: FINE times per grid step, the grid's among them
    fine: np.ndarray  #: states at fine_t


#: The fine simulation's steps per step of the verifier's grid (21 points per interval).
FINE = 40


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
    fine_cfg = VerifyConfig(points_per_interval=20 * FINE + 1)
    fine_t, fine = simulate(_problem(knots[-1][:2]), traj, fine_cfg)
    assert np.allclose(fine[_on_grid(fine_t)], dense, rtol=0, atol=1e-9)
    return Swing(t, tau, np.array(knots), dense_t, dense, fine_t, fine)


def _traj(t, knots, tau) -> Trajectory:
    return Trajectory(t=t, q=knots[:, :2], qd=knots[:, 2:], tau=tau, method="test")


def _swing_traj(s: Swing, tau: np.ndarray | None = None) -> Trajectory:
    return _traj(s.t, s.knots, s.tau if tau is None else tau)


def _goal(s: Swing) -> np.ndarray:
    return s.knots[-1, :2]


def _interior(s: Swing) -> np.ndarray:
    """Dense samples strictly between knots."""
    return ~np.isin(np.round(s.dense_t, 12), np.round(s.t, 12))


def _on_grid(fine_t: np.ndarray) -> np.ndarray:
    """Which fine samples are the verifier's grid samples."""
    return np.arange(len(fine_t)) % (20 * FINE + 1) % FINE == 0


def _between(s: Swing) -> np.ndarray:
    """Fine samples strictly between two grid samples, at least a quarter step from both."""
    phase = np.arange(len(s.fine_t)) % (20 * FINE + 1) % FINE
    return (phase >= FINE // 4) & (phase <= FINE - FINE // 4)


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
        "proved",
        "subdivisions",
    }
    assert d["proved"] is True and d["subdivisions"] >= 0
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
    traj = replace(traj, q=traj.q * 0 + np.asarray(START), qd=traj.qd * 0)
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
    # The worst over the grid and the samples the proof added: at least the grid's, at
    # most the true peak.
    true_peak = np.abs(swing.fine[:, 2]).max()
    assert between / limit <= report.speed_ratio <= true_peak / limit * (1 + 1e-9)


def test_speed_tolerance_is_relative_1e_3(swing):
    # The true peak: the grid's misses it by about 1e-3 relative here.
    peak = np.abs(swing.fine[:, 2]).max()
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

    v = tool_velocity_np(hera_arm(), swing.fine[:, :2], swing.fine[:, 2:])
    peak = float(np.linalg.norm(v, axis=-1).max())
    ok = verify(_problem(_goal(swing), tool_speed_limit=peak * 1.01), _swing_traj(swing))
    assert ok.feasible and ok.tool_speed_ratio == pytest.approx(1 / 1.01, rel=1e-4)
    assert ok.tool_speed_ratio <= 1 / 1.01 * (1 + 1e-9)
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
    true_min = swing.fine[:, 0].min()
    assert true_min - lo - 1e-9 <= report.joint_limit_gap <= between - lo


def test_circle_swept_through_between_knots_is_rejected(swing):
    arm = hera_arm()
    tool = joint_positions_np(arm, swing.fine[:, :2])[:, -1]
    # Centre the circle on the tool where it is farthest from every knot pose, at an
    # instant between grid samples too (the grid's own samples pass through it anyway).
    points = np.concatenate([tool, np.zeros((len(tool), 1))], axis=1)
    dist = circle_gaps(arm, swing.knots[:, :2], points).min(axis=(0, 1))
    dist[~_between(swing)] = 0
    k = int(np.argmax(dist))
    r = 0.5 * dist[k]
    circle = np.array([[*tool[k], r]])
    assert r > 0.003 and circle_gaps(arm, swing.knots[:, :2], circle).min() > 0.003
    problem = _problem(_goal(swing), circles=circle.tolist())
    report = verify(problem, _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("circle penetration")
    assert -r - 1e-9 <= report.circle_gap < -0.5 * r  # the tool passes its centre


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
    with pytest.raises(ValueError, match="max_depth"):
        VerifyConfig(max_depth=-1)
    with pytest.raises(ValueError, match="max_subdivisions"):
        VerifyConfig(max_subdivisions=-1)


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


def test_keeps_clearance_is_the_exact_minimum_gap_against_the_clearance():
    """The culled test (`keeps_clearance`) answers as the exact gaps do, on batches of poses
    from far above the body to touching it, with and without circles."""
    from armtraj.datagen.distributions import get_distribution
    from armtraj.geometry import keeps_clearance, pose_clearance, poses_clear

    rng = np.random.default_rng(4)
    for i in range(150):
        problem = get_distribution("hera-reach").sample(11, i)
        arm, circles, body = problem.arm, problem.circles_array, problem.body
        s = np.linspace(0.0, 1.0, 30)[:, None]
        end = np.asarray(problem.goal) + rng.normal(0.0, 0.6, 2)
        poses = (1 - s) * np.asarray(problem.start) + s * end
        gaps = pose_clearance(arm, poses, circles, body)
        exact = float(gaps.min())
        for clearance in (0.0, problem.clearance, 0.05, exact, exact + 1e-9):
            assert keeps_clearance(arm, poses, circles, body, clearance) == (exact >= clearance)
            # pose by pose, in the batch's shape (the joint-space grid's free cells)
            clear = poses_clear(arm, poses.reshape(5, 6, 2), circles, body, clearance)
            np.testing.assert_array_equal(clear, (gaps >= clearance).reshape(5, 6))
        assert keeps_clearance(arm, poses, np.zeros((0, 3)), None, 1e9)
        assert poses_clear(arm, poses, np.zeros((0, 3)), None, 1e9).all()


def test_body_gaps_below_a_level_are_exact_there_and_bounds_above_it_elsewhere():
    """The clearing's body gaps: the bound is a lower bound everywhere, and the lazy gaps
    equal the exact ones wherever either is below the level (per link or one level)."""
    from armtraj.datagen.distributions import get_distribution
    from armtraj.geometry import body_gap_bounds, body_gaps_below

    rng = np.random.default_rng(5)
    for i in range(60):
        problem = get_distribution("hera-reach").sample(12, i)
        arm, body = problem.arm, problem.body
        poses = np.asarray(problem.start) + rng.normal(0.0, 0.8, (40, 2))
        exact = body_gaps(arm, poses, body)
        assert np.all(body_gap_bounds(arm, poses, body) <= exact + 1e-12)
        for level in (0.005, np.array([0.0, 0.03])):
            lazy = body_gaps_below(arm, poses, body, level)
            low = (exact < level) | (lazy < level)
            np.testing.assert_array_equal(lazy[low], exact[low])
            assert np.all(lazy <= exact + 1e-12)


# --------------------------------------------------------------------------------------
# Between the grid's samples: what only the proof can catch. Each case is built so that
# every grid sample passes and the truth (the fine simulation) does not, and each has a
# twin that truly passes, which the proof must accept.


def _grid_poses(s: Swing) -> np.ndarray:
    return s.dense[:, :2]


def _tiny_circle_between_samples(s: Swing, radius: float) -> np.ndarray:
    """A circle of ``radius`` centred on the tool at the instant between grid samples where
    every grid pose is farthest from it."""
    arm = hera_arm()
    tool = joint_positions_np(arm, s.fine[:, :2])[:, -1]
    mid = np.flatnonzero(np.arange(len(s.fine_t)) % (20 * FINE + 1) % FINE == FINE // 2)
    points = np.concatenate([tool[mid], np.zeros((len(mid), 1))], axis=1)
    clear = circle_gaps(arm, _grid_poses(s), points).min(axis=(0, 1))
    k = mid[int(np.argmax(clear))]
    return np.array([[*tool[k], radius]])


def test_tiny_circle_between_grid_samples_is_rejected(swing):
    arm = hera_arm()
    circle = _tiny_circle_between_samples(swing, 3e-4)
    # Construction: every grid sample clears it, the tool passes through its centre.
    assert circle_gaps(arm, _grid_poses(swing), circle).min() > 1e-4
    assert circle_gaps(arm, swing.fine[:, :2], circle).min() < -2.9e-4
    problem = _problem(_goal(swing), circles=circle.tolist())
    report = verify(problem, _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("circle penetration")
    assert report.circle_gap < 0 and report.subdivisions > 0
    # Checking the grid only (the old verifier) accepts it.
    grid_only = verify(problem, _swing_traj(swing), VerifyConfig(prove_between=False))
    assert grid_only.feasible and not grid_only.proved and grid_only.circle_gap > 1e-4
    # The twin without the circle is proved.
    twin = verify(_problem(_goal(swing)), _swing_traj(swing))
    assert twin.feasible and twin.proved, twin.reason


def test_circle_just_clear_of_the_path_between_samples_is_accepted(swing):
    # Beside the path, 0.5 mm off it at the instant of the tiny circle, with a radius the
    # truth clears by 0.1 mm (the fine grid's own error is below 0.04 mm): the grid's
    # 10 ms steps cannot show that, the proof must subdivide to.
    arm = hera_arm()
    centre = _tiny_circle_between_samples(swing, 3e-4)[0, :2]
    tool = joint_positions_np(arm, swing.fine[:, :2])[:, -1]
    k = int(np.argmin(np.linalg.norm(tool - centre, axis=1)))
    v = tool[k + 1] - tool[k - 1]
    normal = np.array([-v[1], v[0]]) / np.linalg.norm(v)
    for sign in (1.0, -1.0):  # the side of the path that link 2 does not sweep
        beside = centre + sign * 5e-4 * normal
        dist = circle_gaps(arm, swing.fine[:, :2], np.array([[*beside, 0.0]])).min()
        if dist > 4e-4:
            break
    circle = np.array([[*beside, dist - 1e-4]])
    report = verify(_problem(_goal(swing), circles=circle.tolist()), _swing_traj(swing))
    assert report.feasible and report.proved, report.reason
    assert report.subdivisions > 0
    assert report.circle_gap >= 1e-4 - 1e-9  # no sample closer than the fine grid's closest


def _shelf_between_samples(s: Swing, above: float):
    """A narrow flat body (0.2 mm wide) under the tool at the instant between grid samples
    where the grid poses are farthest above it; its top ``above`` metres over the tool."""
    arm = hera_arm()
    tool = joint_positions_np(arm, s.fine[:, :2])[:, -1]
    mid = np.flatnonzero(np.arange(len(s.fine_t)) % (20 * FINE + 1) % FINE == FINE // 2)
    best = None
    for k in mid[:: max(1, len(mid) // 60)]:
        x, y = tool[k]
        shelf = Body(poly=(float(y + above),), x_range=(float(x - 1e-4), float(x + 1e-4)))
        margin = body_gaps(arm, _grid_poses(s), shelf).min()
        if best is None or margin > best[0]:
            best = (margin, shelf)
    return best


def test_body_bump_between_grid_samples_is_rejected(swing):
    arm = hera_arm()
    margin, shelf = _shelf_between_samples(swing, 2e-4)
    assert margin > 0  # construction: every grid pose clears it
    assert body_gaps(arm, swing.fine[:, :2], shelf).min() < -1.9e-4  # the truth does not
    body = {"poly": list(shelf.poly), "x_range": list(shelf.x_range)}
    report = verify(_problem(_goal(swing), body=body), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("body penetration")
    assert verify(
        _problem(_goal(swing), body=body), _swing_traj(swing), VerifyConfig(prove_between=False)
    ).feasible  # the grid alone misses it
    # The twin: the same bump lowered until the truth clears it by 0.2 mm.
    floor = Body(poly=(0.0,), x_range=shelf.x_range)
    lowest = body_gaps(arm, swing.fine[:, :2], floor).min()  # the arm's lowest y over it
    twin = {"poly": [float(lowest - 2e-4)], "x_range": list(shelf.x_range)}
    report = verify(_problem(_goal(swing), body=twin), _swing_traj(swing))
    assert report.feasible and report.proved, report.reason


def test_body_ramp_under_the_tools_chord_between_grid_samples_is_rejected(swing):
    # A sloped profile along the chord of the tool's path between two grid samples, just
    # below it: the link is over the profile's range at both samples and clear of it, and
    # bulges below it in between (the proof's bound on the vertical gap's rate, slope
    # included, is what catches it).
    arm = hera_arm()
    tool = joint_positions_np(arm, swing.fine[:, :2])[:, -1]
    best = None
    for k in range(3):
        for j in range(20):
            i0 = k * (20 * FINE + 1) + FINE * j
            a, b, path = tool[i0], tool[i0 + FINE], tool[i0 : i0 + FINE + 1]
            slope = (b[1] - a[1]) / (b[0] - a[0])
            bulge = (path[:, 1] - (a[1] + slope * (path[:, 0] - a[0]))).min()
            ramp = Body(
                poly=(float(slope), float(a[1] - slope * a[0] + 0.5 * bulge)),
                x_range=(float(min(a[0], b[0])), float(max(a[0], b[0]))),
            )
            margin = body_gaps(arm, _grid_poses(swing), ramp).min()
            if best is None or margin > best[0]:
                best = (margin, ramp)
    margin, ramp = best
    assert margin > 2e-4  # construction: every grid pose clears it
    assert body_gaps(arm, swing.fine[:, :2], ramp).min() < -2e-4  # the truth does not
    assert abs(ramp.poly[0]) > 5  # steep: the slope's share of the bound matters
    body = {"poly": list(ramp.poly), "x_range": list(ramp.x_range)}
    report = verify(_problem(_goal(swing), body=body), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("body penetration")
    twin = {"poly": [ramp.poly[0], ramp.poly[1] - 2 * margin - 2e-4], "x_range": body["x_range"]}
    assert body_gaps(arm, swing.fine[:, :2], Body(tuple(twin["poly"]), ramp.x_range)).min() > 1e-4
    report = verify(_problem(_goal(swing), body=twin), _swing_traj(swing))
    assert report.feasible and report.proved, report.reason


def test_joint_limit_touched_only_between_grid_samples_is_rejected(swing):
    q1 = swing.fine[:, 0]
    grid_min, true_min = swing.dense[:, 0].min(), q1.min()
    assert grid_min - true_min > 1e-6  # construction: the dip's bottom is between samples
    lo = 0.5 * (grid_min + true_min)
    arm = _arm_dict(joint_limits=[[lo, 3.0], [-3.0, 3.0]])
    report = verify(_problem(_goal(swing), arm), _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("joint limit")
    assert verify(
        _problem(_goal(swing), arm), _swing_traj(swing), VerifyConfig(prove_between=False)
    ).feasible
    twin = _arm_dict(joint_limits=[[true_min - 1e-6, 3.0], [-3.0, 3.0]])
    report = verify(_problem(_goal(swing), twin), _swing_traj(swing))
    assert report.feasible and report.proved, report.reason


def test_speed_over_the_limit_only_between_grid_samples_is_rejected(swing):
    qd1 = np.abs(swing.fine[:, 2])
    grid_max, true_max = np.abs(swing.dense[:, 2]).max(), qd1.max()
    assert true_max > grid_max * (1 + 1e-4)  # construction: the peak is between samples
    # Within tolerance at every grid sample, beyond it at the peak.
    limit = float(np.sqrt(grid_max * true_max)) / (1 + SPEED_RTOL)
    problem = _problem(_goal(swing), _arm_dict(velocity_limit=[limit, 20.0]))
    report = verify(problem, _swing_traj(swing))
    assert not report.feasible and report.reason.startswith("joint speed")
    assert report.speed_ratio > 1 + SPEED_RTOL
    assert verify(problem, _swing_traj(swing), VerifyConfig(prove_between=False)).feasible
    twin_limit = true_max * (1 + 1e-5) / (1 + SPEED_RTOL)
    twin = _problem(_goal(swing), _arm_dict(velocity_limit=[twin_limit, 20.0]))
    report = verify(twin, _swing_traj(swing))
    assert report.feasible and report.proved, report.reason


def test_what_cannot_be_proved_is_not_feasible(swing):
    # Without subdivision (max_depth 0) the grid's 10 ms steps settle neither the tiny
    # circle nor a smaller one at the same place: both are reported unproved, never
    # feasible; with subdivision, both are decided (a sample lands inside).
    arm = hera_arm()
    tiny = _tiny_circle_between_samples(swing, 3e-4)
    tool_gap = circle_gaps(arm, swing.fine[:, :2], np.array([[*tiny[0, :2], 0.0]])).min()
    near = tiny.copy()
    near[0, 2] = 1e-4
    shallow = VerifyConfig(max_depth=0)
    for circle in (tiny, near):
        problem = _problem(_goal(swing), circles=circle.tolist())
        report = verify(problem, _swing_traj(swing), shallow)
        assert not report.feasible and not report.proved and report.subdivisions == 0
        assert report.reason.startswith("not proved between samples: circle clearance")
        assert report.circle_gap > 0  # every sample clears it: only the proof is missing
        deep = verify(problem, _swing_traj(swing))
        assert deep.proved and not deep.feasible  # decided: a sample inside the circle
        assert deep.reason.startswith("circle penetration")
    assert tool_gap < 1e-4
    # The obstacle-free twin needs no subdivision, so the shallow proof suffices.
    twin = verify(_problem(_goal(swing)), _swing_traj(swing), shallow)
    assert twin.feasible and twin.proved and twin.subdivisions == 0
    # A subdivision budget that runs out is reported likewise.
    report = verify(
        _problem(_goal(swing), circles=tiny.tolist()),
        _swing_traj(swing),
        VerifyConfig(max_subdivisions=0),
    )
    assert not report.feasible and not report.proved
    assert "not proved between samples" in report.reason


def test_foreign_trajectory_with_only_the_required_keys_verifies(swing):
    ours = _swing_traj(swing)
    foreign = {
        "schema": "armtraj.trajectory/1",
        "t": ours.t.tolist(),
        "q": ours.q.tolist(),
        "qd": ours.qd.tolist(),
        "tau": ours.tau.tolist(),
    }
    traj = Trajectory(t=foreign["t"], q=foreign["q"], qd=foreign["qd"], tau=foreign["tau"])
    problem = _problem(_goal(swing), circles=[[0.1, 0.3, 0.01]])
    report = verify(problem, traj)
    assert report.feasible and report.proved, report.reason
    assert report == verify(problem, ours)  # metadata plays no part


def test_three_link_arm_is_proved_and_checked_between_samples():
    from armtraj.arm import planar3_arm

    arm = planar3_arm()
    arm_d = arm.to_dict()
    arm_d.update(torque_limit=[0.3, 0.3, 0.1], velocity_limit=[10.0, 10.0, 10.0])
    start = (2.356, 0.0, 0.0)
    tau = np.array([[0.12, 0.05, 0.01], [-0.1, -0.04, -0.012]])
    t = np.array([0.0, 0.15, 0.3])
    traj = Trajectory(t=t, q=np.zeros((3, 3)), qd=np.zeros((3, 3)), tau=tau)
    base = {
        "schema": "armtraj.problem/1",
        "arm": arm_d,
        "start": list(start),
        "goal": list(start),
        "circles": [],
        "body": None,
        "clearance": 0.0,
    }
    free = verify(Problem.from_dict(base), traj)
    assert free.proved and free.reason.startswith("goal")  # not rest to rest: only the goal
    fine_t, fine = simulate(
        Problem.from_dict(base), traj, VerifyConfig(points_per_interval=20 * FINE + 1)
    )
    tool = joint_positions_np(Problem.from_dict(base).arm, fine[:, :3])[:, -1]
    k = (20 * FINE + 1) + 7 * FINE + FINE // 2  # interval 2, between grid samples 7 and 8
    circle = [[float(tool[k, 0]), float(tool[k, 1]), 3e-4]]
    problem = Problem.from_dict({**base, "circles": circle})
    grid_t, grid = simulate(problem, traj)
    assert circle_gaps(problem.arm, grid[:, :3], np.array(circle)).min() > 1e-4
    report = verify(problem, traj)
    assert "circle penetration" in report.reason


def test_random_circles_near_the_path_agree_with_the_truth(swing):
    # Circles centred near the tool's path between samples, radii around the distance to
    # it: whenever the fine simulation sees a penetration deeper than its own resolution,
    # the verifier must reject; where the truth is clear by a margin, it should accept.
    arm = hera_arm()
    rng = np.random.default_rng(3)
    tool = joint_positions_np(arm, swing.fine[:, :2])[:, -1]
    inside = np.flatnonzero(_between(swing))
    missed = checked = 0
    for _ in range(16):
        k = rng.choice(inside)
        centre = tool[k] + rng.normal(0.0, 4e-4, 2)
        dist = circle_gaps(arm, swing.fine[:, :2], np.array([[*centre, 0.0]])).min()
        r = max(dist * rng.uniform(0.6, 1.4), 5e-5)
        circles = np.array([[*centre, r]])
        truth = circle_gaps(arm, swing.fine[:, :2], circles).min()
        try:
            problem = _problem(_goal(swing), circles=circles.tolist())
        except InputError:  # the circle covers the start or the goal pose
            continue
        report = verify(problem, _swing_traj(swing))
        checked += 1
        if truth < -3e-5:
            assert not report.feasible, (centre, r, truth)
        elif truth > 3e-5:
            missed += not report.feasible
    assert missed == 0 and checked >= 8


def test_body_edge_gaps_match_sampling():
    # The profile continued flat past its range ends, as the proof measures it for poses
    # near a range end: the exact minimum over the links against dense sampling.
    from armtraj.arm import MOUNT_RADIUS
    from armtraj.geometry import body_edge_gaps, hera_body

    arm, body = hera_arm(), hera_body()
    lo, hi = body.x_range
    rng = np.random.default_rng(5)
    q = rng.uniform(-np.pi, np.pi, (300, 2))
    margin = rng.uniform(0.0, 0.05, (300, 2))
    got = body_edge_gaps(arm, q, body, margin)
    p = joint_positions_np(arm, q)
    s = np.linspace(0.0, 1.0, 4001)[:, None]
    level = body.height(np.array([lo, hi]))
    checked = 0
    for i in range(300):
        for link in range(2):
            a, b = p[i, link], p[i, link + 1]
            if link == 0:
                a = b / arm.lengths[0] * MOUNT_RADIUS
            pts = a + s * (b - a)
            x, y = pts[:, 0], pts[:, 1]
            m = margin[i, link]
            left = (x >= lo - m) & (x <= lo)
            right = (x >= hi) & (x <= hi + m)
            want = min(
                (y[left] - level[0]).min() if left.any() else np.inf,
                (y[right] - level[1]).min() if right.any() else np.inf,
            )
            if np.isinf(want):  # no sample in the bands (the exact value may see a sliver)
                continue
            checked += 1
            assert got[i, link] <= want + 1e-12
            assert got[i, link] >= want - 1e-4  # within the sampling's resolution
    assert checked > 30
