"""The fast check against the reference verifier where their margins matter.

Each case puts one constraint a hair from a solved motion, where a check with margins tuned
to the HERA preset, or one that looks only at grid points, gets it wrong: the fast check must
reject what the reference rejects, and still pass the same case moved clear. The sweep runs
the benchmark's near-miss generator (`bench/bench_fastcheck.py`) on a few solved tasks.
"""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

from armtraj.arm import joint_positions_np, tool_velocity_np
from armtraj.check.fastcheck import FastChecker
from armtraj.check.verifier import VerifyConfig, simulate, verify
from armtraj.geometry import Body, body_gaps, circle_gaps
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import OCPConfig
from armtraj.problem import Problem


def _bench():
    path = Path(__file__).resolve().parents[1] / "bench" / "bench_fastcheck.py"
    spec = importlib.util.spec_from_file_location("bench_fastcheck", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while building
    spec.loader.exec_module(module)
    return module


bench = _bench()


def _task(goal, N: int):
    problem = Problem.from_dict(
        {"schema": "armtraj.problem/1", "arm": "hera", "start": [2.356, 0.0], "goal": goal}
    )
    traj = solve(problem, config=OCPConfig(N=N), check=False)
    assert traj.status == "ok"
    return problem, traj


@pytest.fixture(scope="module")
def reach():
    """A HERA reach at N = 50, within its limits."""
    return _task([1.475, 0.6], 50)


def _dense(problem, traj, points=401):
    _, states = simulate(problem, traj, VerifyConfig(points_per_interval=points))
    n = problem.arm.n
    return states[:, :n], states[:, n:]


def _within_speed_limits(problem, traj):
    """The solved path slowed down to 0.999 of the speed limits where it overshoots them
    between knots (the OCP bounds speeds at its collocation points)."""
    assert traj.status == "ok"
    _, qd = _dense(problem, traj, 101)
    peak = float(np.max(np.abs(qd) / problem.arm.velocity_limit))
    return bench.scaled(traj, max(1.0, peak / 0.999))


def _both(problem, traj):
    fast = FastChecker(problem.arm, traj.n_intervals).check(problem, traj)
    return fast, verify(problem, traj)


def test_narrow_bump_between_check_points_is_rejected():
    """A custom body that is one bump 3 mm wide and 1 cm deep, under link 2 where the arm
    comes down around a circle: exact gap -2 mm, found between the reference's grid times
    and 3.5 mm from the nearest of 13 points sampled along link 2 (where a sampled check
    sees only the bump's foot, 8 mm lower)."""
    problem = Problem.from_dict(
        {
            "schema": "armtraj.problem/1",
            "arm": "hera",
            "start": [2.356, 0.0],
            "goal": [0.6335, -0.0064],
            "circles": [[0.0, 0.1886, 0.039]],
        }
    )
    # The bump is placed on this motion (the one solved with the body's rows from the start).
    config = OCPConfig(N=50, lazy_body=False)
    traj = _within_speed_limits(problem, solve(problem, config=config, check=False))
    P = 401
    q, _ = _dense(problem, traj, P)
    x0, w, depth = 0.178, 1.5e-3, 1e-2
    cap = np.poly1d([-depth / w**2, 2 * depth / w**2 * x0, -depth / w**2 * x0**2])
    coeffs, x_range = np.array(cap.coeffs, float), (x0 - w, x0 + w)
    gaps = body_gaps(problem.arm, q, Body(tuple(coeffs), x_range))
    i, link = np.unravel_index(np.argmin(gaps), gaps.shape)
    closest = float(gaps[i, link])
    # The closest approach: link 2, inside the motion, between grid times, between samples.
    assert link == 1 and 0.5 < i / P < traj.n_intervals - 0.5
    assert 0.2 < (i % P) / (P - 1) * 20 % 1 < 0.8
    p = joint_positions_np(problem.arm, q[i])
    along = (x0 - p[1, 0]) / (p[2, 0] - p[1, 0]) * 12
    assert abs(along - round(along)) / 12 * problem.arm.lengths[1] > w + 1e-3

    def with_gap(gap):
        c = coeffs.copy()
        c[-1] += closest - gap
        return bench._with(problem, body={"poly": list(map(float, c)), "x_range": list(x_range)})

    fast, ref = _both(with_gap(-2e-3), traj)
    assert not ref.feasible and "body" in ref.reason
    assert not fast.feasible and "body" in fast.reason, fast
    assert fast.body_gap <= ref.body_gap
    fast, ref = _both(with_gap(3e-3), traj)
    assert ref.feasible and fast.feasible, (fast, ref.reason)


def test_coarse_grid_circle_between_grid_points_is_rejected():
    """N = 3 (intervals of 0.1 s): a 3 mm circle beside the tool's path, which it cuts
    0.3 mm deep half way between two of the reference's grid times, clear at all of them."""
    problem, traj = _task([1.475, 0.6], 3)
    traj = _within_speed_limits(problem, traj)
    P = 2001
    q, qd = _dense(problem, traj, P)
    i = P + int(round(10.5 / 20 * (P - 1)))  # interval 1, between grid times 10 and 11
    p = joint_positions_np(problem.arm, q[i])
    v = tool_velocity_np(problem.arm, q[i], qd[i])
    side = np.array([-v[1], v[0]]) / np.linalg.norm(v)
    side *= np.sign(side @ (p[2] - p[1]))  # away from the link
    centre = p[2] + 3e-3 * side
    closest = float(circle_gaps(problem.arm, q, np.array([[*centre, 0.0]])).min())

    def with_gap(gap):
        return bench._with(problem, circles=[[*map(float, centre), closest - gap]])

    inside = with_gap(-3e-4)
    _, grid = simulate(inside, traj)  # the reference's own grid: clear at every sample
    assert circle_gaps(inside.arm, grid[:, :2], inside.circles_array).min() > 0
    fast, ref = _both(inside, traj)
    assert not ref.feasible and "circle" in ref.reason
    assert not fast.feasible and "circle" in fast.reason, fast
    fast, ref = _both(with_gap(1.5e-3), traj)
    assert ref.feasible and fast.feasible, (fast, ref.reason)


def test_joint_limit_between_grid_points():
    """N = 4: joint 1 dips 0.13 rad below both its start and its goal, deepest between two
    of the reference's grid times; a lower limit half way between the dip and the grid's
    lowest sample."""
    problem, traj = _task([2.0, -1.0], 4)
    traj = _within_speed_limits(problem, traj)
    q, _ = _dense(problem, traj, 2001)
    low = float(q[:, 0].min())
    assert low < min(problem.start[0], problem.goal[0]) - 0.1  # the dip is interior
    _, grid = simulate(problem, traj)
    above = float(grid[:, 0].min()) - low
    assert above > 1e-5  # the grid's samples miss the bottom of the dip

    def with_limit(lo):
        arm = bench._arm_with(problem, joint_limits=[[lo, 10.0], [-10.0, 10.0]])
        return bench._with(problem, arm=arm)

    fast, ref = _both(with_limit(low + above / 2), traj)
    assert not ref.feasible and "joint limit" in ref.reason
    assert not fast.feasible and "joint limits" in fast.reason, fast
    fast, ref = _both(with_limit(low - 2e-3), traj)
    assert ref.feasible and fast.feasible, (fast, ref.reason)


def test_tool_speed_limit_at_the_peak(reach):
    """A tool-speed limit 0.15% below the motion's peak (the tolerance is 0.1%), and 0.07%."""
    problem, traj = reach
    q, qd = _dense(problem, traj)
    peak = float(np.linalg.norm(tool_velocity_np(problem.arm, q, qd), axis=-1).max())
    fast, ref = _both(bench._with(problem, tool_speed_limit=peak / 1.0015), traj)
    assert not ref.feasible and "tool speed" in ref.reason
    assert not fast.feasible and "tool speed" in fast.reason, fast
    assert fast.tool_speed_ratio >= ref.tool_speed_ratio
    fast, ref = _both(bench._with(problem, tool_speed_limit=peak / 1.0007), traj)
    assert ref.feasible and fast.feasible, (fast, ref.reason)


def test_sweep_never_passes_what_the_reference_rejects():
    """The benchmark's near misses (circles, bumps, joint, tool, speed and torque limits,
    slowed and jittered) on a HERA task at N = 50 and one on a coarse grid."""
    rng = np.random.default_rng(7)
    families = (("hera", "hera", 50), ("coarse", "hera", None))
    base = itertools.islice(bench.bases(rng, families), 2)
    checkers: dict = {}
    outcomes = []
    for case in itertools.islice(bench.near_misses(rng, base), 40):
        key = bench.checker_key(case.problem, case.traj.n_intervals)
        if key not in checkers:
            checkers[key] = FastChecker(case.problem.arm, case.traj.n_intervals)
        fast = checkers[key].check(case.problem, case.traj).feasible
        ref = verify(case.problem, case.traj).feasible
        outcomes.append((fast, ref, case.family, case.perturbation, case.placement))
    assert len(outcomes) >= 36
    false_passes = [o for o in outcomes if o[0] and not o[1]]
    assert not false_passes
    assert sum(o[1] for o in outcomes) >= 5 and sum(not o[1] for o in outcomes) >= 5


def test_the_body_bounds_of_whole_links_and_pieces_are_below_the_exact_gaps():
    """The check's culling bounds (whole links, and links cut in pieces) never exceed the
    exact gap of a segment over the body, and the pieces' is the tighter."""
    from armtraj.check.fastcheck import _body_lower_bound, _profile
    from armtraj.geometry import _segment_body_gap, hera_body

    body = hera_body()
    prof = _profile(body)
    lo, hi = body.x_range
    rng = np.random.default_rng(5)
    a = np.column_stack([rng.uniform(lo - 0.1, hi + 0.1, 400), rng.uniform(0.0, 0.3, 400)])
    b = a + rng.normal(0.0, 0.15, (400, 2))
    exact = _segment_body_gap(body, a, b)
    whole = _body_lower_bound(prof, a[:, None], b[:, None], np.zeros(1), 1)[:, 0]
    pieces = _body_lower_bound(prof, a[:, None], b[:, None], np.zeros(1), 4)[:, 0]
    over = np.isfinite(exact)
    assert over.sum() > 200
    assert np.all(whole[over] <= exact[over] + 1e-15)
    assert np.all(pieces[over] <= exact[over] + 1e-15)
    assert np.all(pieces[over] >= whole[over] - 1e-15) and np.any(pieces > whole + 1e-3)
