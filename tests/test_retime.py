"""Paths from predictions and their time-optimal retiming (armtraj.path, armtraj.retime)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from armtraj.arm import Arm, hera_arm, planar3_arm
from armtraj.geometry import (
    Body,
    body_gaps,
    body_gaps_with_gradient,
    circle_gaps,
    circle_gaps_with_gradient,
    hera_body,
)
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import MinTimeOCP
from armtraj.paper import load_case
from armtraj.planner.path import ArcPath, PathConfig, clear_path, fit_path, fit_paths, line_path
from armtraj.planner.projection import Projector
from armtraj.planner.retime import RetimeConfig, Retimer, speed_bound
from armtraj.problem import Problem
from armtraj.trajectory import Guess


@pytest.fixture(scope="module")
def case1():
    problem = load_case(1)
    return problem, solve(problem, starts=1)


def arm_of(links: int) -> Arm:
    """HERA's arm, or the 3-link preset of its size."""
    return hera_arm() if links == 2 else planar3_arm()


def _guess(traj) -> Guess:
    return Guess(traj.t_f, traj.q, traj.qd, traj.tau)


def test_retiming_the_optimal_path_recovers_the_optimal_time(case1):
    # The optimum is the fastest timing of its own path: retiming that path (through the spline
    # fit, with no margins) must land within the two discretisations' difference of its t_f.
    problem, exact = case1
    assert exact.status == "ok"
    retimer = Retimer(problem.arm, RetimeConfig(torque_margin=0.0, speed_margin=0.0))
    retimed = retimer.retime(problem, fit_path(_guess(exact), PathConfig()), exact.n_intervals)
    assert retimed is not None
    assert retimed.t_f == pytest.approx(exact.t_f, rel=0.01)


def test_retimed_trajectory_respects_the_limits_and_rests_at_both_ends(case1):
    problem, exact = case1
    cfg = RetimeConfig()
    retimed = Retimer(problem.arm, cfg).retime(
        problem, fit_path(_guess(exact), PathConfig()), exact.n_intervals
    )
    vmax, tau_max = np.asarray(problem.arm.velocity_limit), np.asarray(problem.arm.torque_limit)
    assert np.max(np.abs(retimed.qd) / vmax) <= 1.0
    assert np.max(np.abs(retimed.tau) / tau_max) <= 1.0
    assert np.allclose(retimed.qd[[0, -1]], 0.0)
    assert np.allclose(retimed.q[0], problem.start) and np.allclose(retimed.q[-1], problem.goal)
    # The same path made slower is retimed to the same speed: the timing is the path's own.
    slow = Guess(exact.t_f * 3, exact.q, exact.qd / 3, exact.tau / 9)
    again = Retimer(problem.arm, cfg).retime(problem, fit_path(slow, PathConfig()), 50)
    assert again.t_f == pytest.approx(retimed.t_f, rel=1e-3)


def test_a_timing_knows_its_t_f_before_it_is_sampled(case1):
    # The planner ranks hypotheses by the unsampled timing's t_f: it must be the sampled one's.
    problem, exact = case1
    retimer = Retimer(problem.arm)
    path = fit_path(_guess(exact), PathConfig())
    timing = retimer.timing(problem, path)
    sampled = timing.sample(exact.n_intervals)
    assert timing.t_f == sampled.t_f
    assert sampled.q.shape == (exact.n_intervals + 1, 2) and sampled.tau.shape == (50, 2)
    again = retimer.retime(problem, path, exact.n_intervals)
    assert again.t_f == sampled.t_f and np.array_equal(again.tau, sampled.tau)


def test_a_tool_speed_limit_slows_the_retimed_motion(case1):
    problem, exact = case1
    path = fit_path(_guess(exact), PathConfig())
    free = Retimer(problem.arm).retime(problem, path, 50)
    slow = replace(problem, tool_speed_limit=0.2)
    limited = Retimer(problem.arm).retime(slow, path, 50)
    assert limited.t_f > free.t_f
    from armtraj.arm import tool_velocity_np

    assert (
        np.max(np.linalg.norm(tool_velocity_np(problem.arm, limited.q, limited.qd), axis=1)) <= 0.2
    )


def test_a_speed_scale_lowers_the_limits_only_where_it_is_set():
    # The second half of a speed-limited line at 80% of the limits: the knots there keep to
    # 80%, the first half runs at the full limit, and the motion takes longer, but less
    # than the whole line at 80%.
    problem = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": [0.6, 0.0]}
    )
    retimer = Retimer(problem.arm)
    path = line_path(problem.start, problem.goal, PathConfig())
    free = retimer.retime(problem, path, 50)
    grid = retimer.config.grid
    half = np.where(np.arange(grid + 1) >= grid // 2, 0.8, 1.0)
    slowed = retimer.retime(problem, path, 50, speed_scale=half)
    vmax = np.asarray(problem.arm.velocity_limit)
    at = retimer.grid_positions(path, slowed.q)
    ratio = np.max(np.abs(slowed.qd) / vmax, axis=1)
    assert np.all(np.diff(at) >= 0) and at[0] == 0 and at[-1] == grid
    assert np.max(ratio[at > grid // 2]) <= 0.8 * (1 - retimer.config.speed_margin) + 1e-9
    assert np.max(ratio[at < grid // 2]) > 0.95
    uniform = retimer.retime(problem, path, 50, speed_scale=np.full(grid + 1, 0.8))
    assert free.t_f < slowed.t_f < uniform.t_f


def test_a_speed_scale_lowers_the_tool_speed_limit_there_too():
    """Where the tool's limit binds, a speed scale slows the tool there: the local slow-downs
    of the planner's projection rounds act on whichever limit the motion came out over."""
    from armtraj.arm import tool_velocity_np

    problem = Problem.from_dict(
        {
            "schema": "armtraj.problem/1",
            "arm": "hera",
            "start": [2.356, 0.0],
            "goal": [0.6, 0.0],
            "tool_speed_limit": 0.25,
        }
    )
    retimer = Retimer(problem.arm)
    path = line_path(problem.start, problem.goal, PathConfig())
    grid = retimer.config.grid
    half = np.where(np.arange(grid + 1) >= grid // 2, 0.8, 1.0)
    free, slowed = retimer.retime(problem, path, 50), retimer.retime(problem, path, 50, half)
    tool = np.linalg.norm(tool_velocity_np(problem.arm, slowed.q, slowed.qd), axis=1) / 0.25
    at = retimer.grid_positions(path, slowed.q)
    assert np.max(tool[at > grid // 2]) <= 0.8 * (1 - retimer.config.speed_margin) + 1e-9
    assert np.max(tool[at < grid // 2]) > 0.95  # the tool's limit binds: not the joints'
    assert slowed.t_f > free.t_f


def test_a_pose_that_gravity_pulls_harder_than_the_motors_hold_cannot_be_retimed():
    arm = Arm(
        lengths=(0.3, 0.3),
        com=(0.15, 0.15),
        mass=(1.0, 1.0),
        inertia=(0.01, 0.01),
        torque_limit=(0.5, 0.5),  # < the 1.3 N m that gravity needs at the horizontal
        velocity_limit=(3.0, 3.0),
        gravity=9.81,
    )
    problem = Problem(arm=arm, start=(0.0, 0.0), goal=(0.4, 0.0), body=None)
    line = np.linspace(problem.start, problem.goal, 51)
    guess = Guess(1.0, line, np.zeros_like(line), np.zeros((50, 2)))
    assert Retimer(arm).retime(problem, fit_path(guess, PathConfig()), 50) is None


def test_arc_length_parametrisation_has_unit_speed():
    line = np.linspace([0.0, 0.0], [0.3, -0.4], 51)
    t = np.linspace(0, 1, 51)
    curve = line + 0.05 * np.sin(np.pi * t)[:, None]
    path = fit_path(
        Guess(1.0, curve, np.gradient(curve, t, axis=0), np.zeros((50, 2))), PathConfig()
    )
    arc = ArcPath(path)
    _, unit, _ = arc.derivatives(np.linspace(0, arc.length, 30))
    assert np.allclose(np.linalg.norm(unit, axis=1), 1.0)
    assert arc.length >= 0.5  # at least the chord


def test_heads_fitted_together_equal_each_fitted_alone(case1):
    _, exact = case1
    slow = Guess(exact.t_f * 2, exact.q[::-1], -exact.qd[::-1] / 2, exact.tau)
    together = fit_paths([_guess(exact), slow], PathConfig())
    for guess, path in zip([_guess(exact), slow], together, strict=True):
        alone = fit_path(guess, PathConfig())
        np.testing.assert_array_equal(path.t, alone.t)
        np.testing.assert_allclose(path.c, alone.c, rtol=0, atol=1e-12)


def test_the_line_path_runs_along_the_line_from_rest_to_rest():
    start, goal = np.array([2.356, 0.0]), np.array([0.4, -1.1])
    path = line_path(start, goal, PathConfig())
    s = np.linspace(0, 1, 200)
    q = path(s)
    along = (q - start) @ (goal - start) / np.sum((goal - start) ** 2)
    np.testing.assert_allclose(q, start + along[:, None] * (goal - start), atol=1e-12)
    assert np.all(np.diff(along) > 0) and along[0] == 0 and along[-1] == pytest.approx(1)
    np.testing.assert_allclose(path(np.array([0.0, 1.0]), 1), 0.0, atol=1e-12)  # at rest


def test_circle_gap_gradient_matches_geometry_and_finite_differences():
    arm = load_case(1).arm
    rng = np.random.default_rng(3)
    q = rng.uniform(-2, 2, (7, 2))
    circles = np.array([[0.1, 0.15, 0.02], [-0.12, 0.2, 0.03]])
    gaps, grad = circle_gaps_with_gradient(arm, q, circles)
    np.testing.assert_allclose(gaps, circle_gaps(arm, q, circles), atol=1e-12)
    eps = 1e-7
    for j in range(2):
        dq = np.zeros_like(q)
        dq[:, j] = eps
        numeric = (circle_gaps(arm, q + dq, circles) - circle_gaps(arm, q - dq, circles)) / (
            2 * eps
        )
        np.testing.assert_allclose(grad[..., j], numeric, atol=1e-6)


@pytest.mark.parametrize("links", [2, 3])
def test_body_gap_gradient_is_exact_where_the_minimiser_is_inside_at_an_end_or_at_the_range(
    links,
):
    """`body_gaps_with_gradient`: the gaps of `body_gaps` and their gradients, equal to
    central differences for every kind of minimiser (a stationary point of the link's gap,
    a link end, an end of the profile's x range that slides along the link)."""
    arm = arm_of(links)
    rng = np.random.default_rng(links)
    q = rng.uniform(-0.5, 3.6, (4000, links))
    for body in (hera_body(), Body((2.0, 0.1, -0.05), (-0.2, 0.15))):
        gaps, grad = body_gaps_with_gradient(arm, q, body)
        np.testing.assert_array_equal(gaps, body_gaps(arm, q, body))
        eps = 1e-7
        shifts = eps * np.eye(links)
        with np.errstate(invalid="ignore"):  # inf - inf where a link is off the profile
            numeric = np.stack(
                [
                    (body_gaps(arm, q + e, body) - body_gaps(arm, q - e, body)) / (2 * eps)
                    for e in shifts
                ],
                axis=-1,
            )
        over = np.isfinite(gaps)
        assert over.sum() > 1000
        np.testing.assert_allclose(grad[over], numeric[over], atol=1e-6)
        assert np.all(grad[~over] == 0.0)


def test_clearing_pushes_a_path_out_of_a_circle_it_cuts_and_leaves_a_clear_one_alone(case1):
    problem, exact = case1
    cfg = PathConfig()
    path = fit_path(_guess(exact), cfg)
    s = np.linspace(0, 1, 400)
    # a circle that the tool tip cuts by 3 mm at the path's midpoint pose: a local repair
    # (a circle in the middle of the swept area needs another route, which is the fallback's)
    from armtraj.arm import joint_positions_np

    mid = joint_positions_np(problem.arm, path(0.5))
    along = (mid[2] - mid[1]) / np.linalg.norm(mid[2] - mid[1])
    centre = mid[2] + 0.007 * along
    circles = np.array([[centre[0], centre[1], 0.01]])
    assert circle_gaps(problem.arm, path(s), circles).min() < 0
    cleared = clear_path(path, problem.arm, circles, problem.clearance, cfg)
    assert circle_gaps(problem.arm, cleared(s), circles).min() >= problem.clearance * 0.9
    np.testing.assert_allclose(cleared(np.array([0.0, 1.0])), path(np.array([0.0, 1.0])))
    far = np.array([[1.0, 1.0, 0.01]])
    assert clear_path(path, problem.arm, far, problem.clearance, cfg) is not None
    np.testing.assert_array_equal(
        clear_path(path, problem.arm, far, problem.clearance, cfg).c, path.c
    )
    # a target per link and circle: 12 mm for the tool's link, nothing asked of link 1
    target = np.array([[0.0], [0.012]])
    farther = clear_path(path, problem.arm, circles, target, cfg)
    gaps = circle_gaps(problem.arm, farther(s), circles).min(axis=0)
    assert gaps[1, 0] >= 0.012 - 2 * cfg.clear_tolerance
    assert gaps[1, 0] > circle_gaps(problem.arm, cleared(s), circles).min() + 0.004


def test_clearing_the_optimal_path_keeps_its_time():
    """Paper case 2's optimum grazes its circle at the clearance, and a spline fit shaves a
    fraction of a millimetre off that: clearing it back (here with no tolerance, so that it
    must move the path) may not turn this into a detour the retiming slows down for. The old
    clearing (least change at every violated sample, 2 mm beyond the clearance) cost +30%."""
    problem = load_case(2)
    exact = solve(problem, starts=4)
    cfg = PathConfig(clear_tolerance=0.0)
    path = fit_path(_guess(exact), cfg)
    s = np.linspace(0, 1, cfg.clear_samples)
    assert circle_gaps(problem.arm, path(s), problem.circles_array).min() < problem.clearance
    cleared = clear_path(path, problem.arm, problem.circles_array, problem.clearance, cfg)
    after = circle_gaps(problem.arm, cleared(s), problem.circles_array).min()
    assert after >= problem.clearance - 1e-5
    retimed = Retimer(problem.arm).retime(problem, cleared, exact.n_intervals)
    assert retimed is not None and retimed.t_f <= 1.03 * exact.t_f


@pytest.mark.parametrize("links", [2, 3])
def test_the_clearings_compiled_circle_gaps_are_numpys(links):
    """The clearing's compiled kernel gives `geometry.circle_gaps_with_gradient`'s gaps and
    gradients (to rounding), for any link count, in its (S, n links, C, n joints) layout."""
    from armtraj.planner.path import _circle_kernel

    arm = arm_of(links)
    circles = np.array([[0.1, 0.15, 0.02], [-0.12, 0.1, 0.03], [0.0, 0.25, 0.01]])
    q = np.random.default_rng(links).uniform(-3.0, 3.0, (64, links))
    gaps, grad = _circle_kernel(arm, len(circles), len(q))(q.T, circles.T)
    S, n, C = len(q), links, len(circles)
    gaps = gaps.T.reshape(S, n, C)
    grad = grad.T.reshape(S, n, n, C).transpose(0, 2, 3, 1)
    expected_gaps, expected_grad = circle_gaps_with_gradient(arm, q, circles)
    np.testing.assert_allclose(gaps, expected_gaps, atol=1e-14)
    np.testing.assert_allclose(grad, expected_grad, atol=1e-12)


@pytest.mark.parametrize(
    "links, circles, body",
    [(2, 1, False), (2, 3, False), (3, 2, False), (2, 1, True), (2, 0, True)],
)
def test_the_clearings_compiled_step_is_the_least_bending_step(links, circles, body):
    """One compiled Gauss-Newton step of `clear_path` against the step written out here
    from its definition: the deepest sample of each violated stretch of each link's gap to
    each circle (and to the body), each a row (its basis row times its gap's gradient),
    W G^T (G W G^T + d I)^-1 need with W the inverse bending metric and d 1e-6 times the
    mean of diag(G W G^T), capped at `clear_step`."""
    from scipy.interpolate import BSpline

    from armtraj.arm import joint_positions_np
    from armtraj.geometry import Body, body_gaps_with_gradient
    from armtraj.planner.path import _basis_at, _body_rows, _clamped_knots, _clearing_step

    arm, cfg, m = arm_of(links), PathConfig(), 16
    rng = np.random.default_rng(links + circles)
    ctrl = np.linspace(rng.uniform(-1, 1, links), rng.uniform(-1, 1, links), m)
    ctrl[2:-2] += rng.normal(0.0, 0.1, (m - 4, links))
    path = BSpline(_clamped_knots(m), ctrl, 3)
    basis = _basis_at(tuple(path.t), cfg.clear_samples)
    q = basis @ ctrl
    # circles on the path's poses (a link's end a few mm inside each): cut by the path
    poses = joint_positions_np(arm, path(rng.uniform(0.2, 0.8, circles)))
    centres = [pose[-1] + rng.normal(0.0, 0.004, 2) for pose in poses]
    obstacles = np.array([[x, y, 0.02] for x, y in centres]).reshape(-1, 3)
    clearance = np.full((links, circles + body), 0.005)
    gaps, grad = circle_gaps_with_gradient(arm, q, obstacles)  # (S, n, C [, n])
    rows = ()
    if body:  # a flat top through the middle of the tool's heights: cut by the path
        tool_y = joint_positions_np(arm, q)[:, -1, 1]
        top = Body(poly=(float(np.median(tool_y)),), x_range=(-2.0, 2.0))
        body_gap, body_grad = body_gaps_with_gradient(arm, q, top)
        body_gap[0] = np.inf  # as where a link has no point over the body's x range
        gaps = np.concatenate([gaps, body_gap[..., None]], axis=-1)
        grad = np.concatenate([grad, body_grad[:, :, None, :]], axis=2)
        rows = _body_rows(arm, q, top, body_gap, clearance[:, -1])

    step = _clearing_step(arm, circles, body, tuple(path.t), cfg)
    levels = np.append(clearance[:, :circles].ravel(), clearance[:, circles:].ravel())
    moved, active = step(ctrl, obstacles.T, levels, *rows)
    assert active

    need = clearance - gaps
    deepest = need > 0
    deepest[1:] &= need[1:] >= need[:-1]
    deepest[:-1] &= need[:-1] >= need[1:]
    hit = np.argwhere(deepest)
    G = np.stack([np.kron(basis[i, 2 : m - 2], grad[i, link, c]) for i, link, c in hit])
    bending = np.diff(np.eye(m), 2, axis=0)[:, 2 : m - 2]
    metric = bending.T @ bending + cfg.clear_stiffness * np.eye(m - 4)
    W = np.kron(np.linalg.inv(metric), np.eye(links))
    GWG = G @ W @ G.T
    damping = 1e-6 * np.trace(GWG) / len(hit) + 1e-12
    expected = W @ G.T @ np.linalg.solve(GWG + damping * np.eye(len(hit)), need[tuple(hit.T)])
    expected *= min(1.0, cfg.clear_step / np.max(np.abs(expected)))
    free = ctrl[2 : m - 2] + expected.reshape(m - 4, links)
    np.testing.assert_allclose(moved[2 : m - 2], free, atol=1e-10)
    np.testing.assert_array_equal(moved[[0, 1, -2, -1]], ctrl[[0, 1, -2, -1]])
    # where every gap is within the tolerance of the clearance, no step
    far = () if not body else (np.full_like(rows[0], np.inf), rows[1])  # no point over it
    still, idle = step(ctrl, obstacles.T, np.full(levels.shape, -1.0), *far)
    assert not idle
    np.testing.assert_array_equal(still, ctrl)


@pytest.mark.parametrize("joints", [2, 3])
def test_the_backward_steps_elimination_is_the_points_linear_program(joints):
    """Fourier-Motzkin over the torque rows and the transition gives the LP's largest x (and
    fails exactly where the LP has no point), including joints whose torque has no u."""
    from scipy.optimize import linprog

    from armtraj.planner.retime import _backward_step

    step_fn, rng = _backward_step(joints), np.random.default_rng(7)
    for trial in range(60):
        a = rng.normal(size=joints) * rng.choice([0.05, 1.0])
        if trial % 5 == 0:
            a[rng.integers(joints)] = 0.0  # a joint whose torque does not depend on u
        b, c = rng.normal(size=joints), rng.normal(size=joints) * 2
        tau_hi = rng.uniform(0.5, 4.0, size=joints)
        K, x_max, step = rng.uniform(0.0, 20.0), rng.uniform(1.0, 30.0), 0.02
        top, fail = (float(v) for v in step_fn(K, a, b, c, x_max, step, tau_hi))
        # variables (u, x): torque rows, 0 <= x + 2 step u <= K, 0 <= x <= x_max
        rows = np.vstack([np.c_[a, b], np.c_[-a, -b], [[2 * step, 1.0]], [[-2 * step, -1.0]]])
        limits = np.concatenate([tau_hi - c, tau_hi + c, [K, 0.0]])
        lp = linprog([0.0, -1.0], rows, limits, bounds=[(None, None), (0.0, x_max)])
        assert bool(fail) == (lp.status == 2), trial
        if lp.status == 0:
            assert top == pytest.approx(lp.x[1], rel=1e-7, abs=1e-9), trial


@pytest.mark.parametrize("links", [2, 3])
def test_the_line_timed_at_the_speed_bound_ramps_over_one_interval_at_each_end(links):
    """`Retimer.speed_bound_guess`: rest to rest along the line, the slowest joint cruising
    at the given fraction of its limit from the second knot to the second-last, t_f the
    speed bound over that fraction; close to the collocation equations (under gravity too),
    so that a projection hardly moves it; ``scale`` lowers the knots it is given, at a cost
    in time of the distance it loses; and no such timing where the torque or the tool
    speed cannot follow it."""
    arm = replace(arm_of(links), gravity=9.81)
    start = np.array([0.3, 0.2, -0.1][:links])
    goal = np.array([0.5, -0.1, 0.2][:links])
    problem = Problem(arm, tuple(start), tuple(goal), body=None)
    retimer, N, speed = Retimer(arm), 50, 0.999
    guess = retimer.speed_bound_guess(problem, N, 3, speed)
    assert guess.t_f == pytest.approx(speed_bound(problem, N) / speed, rel=1e-12)
    slowest = np.max(np.abs(guess.qd) / np.asarray(arm.velocity_limit), axis=1)
    assert slowest[0] == slowest[-1] == 0.0
    np.testing.assert_allclose(slowest[1:-1], speed, rtol=1e-12)
    along = (guess.q - start) / (goal - start)  # the same fraction of the way for each joint
    np.testing.assert_allclose(along, along[:, :1] * np.ones(links), atol=1e-12)
    assert np.all(np.diff(along[:, 0]) > 0) and along[-1, 0] == pytest.approx(1.0)
    ocp = MinTimeOCP(Structure.of(problem), OCPConfig(N=N))
    projected, residual = Projector(ocp).project(problem, guess, 1.0, 8)
    assert residual < 1e-10
    np.testing.assert_allclose(projected.q, guess.q, atol=2e-3)
    np.testing.assert_allclose(projected.tau, guess.tau, atol=0.02 * max(arm.torque_limit))
    scale = np.ones(N + 1)
    scale[[1, -3]] = 0.99, 0.98
    lowered = retimer.speed_bound_guess(problem, N, 3, speed, scale)
    slower = np.max(np.abs(lowered.qd) / np.asarray(arm.velocity_limit), axis=1)
    np.testing.assert_allclose(slower[1:-1], speed * scale[1:-1], rtol=1e-12)
    # each lowered knot loses (1 - f) of an interval's cruise distance: the cruise (N - 1
    # intervals' distance) makes it up
    lost = 0.01 + 0.02
    assert lowered.t_f - guess.t_f == pytest.approx(guess.t_f * lost / (N - 1 - lost), rel=1e-9)
    weak = replace(arm, torque_limit=tuple(0.01 * np.asarray(arm.torque_limit)))
    assert Retimer(weak).speed_bound_guess(replace(problem, arm=weak), N, 3, speed) is None
    gentle = replace(problem, tool_speed_limit=0.05)
    assert retimer.speed_bound_guess(gentle, N, 3, speed) is None


def test_the_tool_line_path_moves_the_tool_along_its_segment():
    """The tool-line hypothesis: from start to goal at rest, the tool within a centimetre of
    the straight segment (the spline's rests bend it near the ends) where the joint-space
    line's tool swings far off it; None where the elbow would have to flip, or for 3 links."""
    from armtraj.arm import joint_positions_np
    from armtraj.geometry import segment_point_distance
    from armtraj.planner.path import tool_line_path

    arm, config = hera_arm(), PathConfig()
    start, goal = np.array([2.356, 0.0]), np.array([1.0, 1.2])
    path = tool_line_path(arm, start, goal, config)
    np.testing.assert_allclose(path(0.0), start, atol=1e-12)
    np.testing.assert_allclose(path(1.0), goal, atol=1e-12)
    assert np.allclose(path([0.0, 1.0], 1), 0.0)  # at rest at both ends
    s = np.linspace(0.0, 1.0, 200)
    ends = joint_positions_np(arm, np.stack([start, goal]))[:, -1]
    off = segment_point_distance(ends[0], ends[1], joint_positions_np(arm, path(s))[:, -1])
    line = line_path(start, goal, config)
    swing = segment_point_distance(ends[0], ends[1], joint_positions_np(arm, line(s))[:, -1])
    assert off.max() < 0.01 < swing.max()
    assert tool_line_path(arm, np.array([1.0, 0.5]), np.array([1.5, -0.5]), config) is None
    three = planar3_arm()
    assert tool_line_path(three, np.zeros(3), np.full(3, 0.3), config) is None
