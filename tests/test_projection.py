"""Projection onto the collocation equations (armtraj.projection)."""

from __future__ import annotations

import numpy as np
import pytest

from armtraj.check.verifier import verify
from armtraj.ocp.exact import solve
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import MinTimeOCP
from armtraj.paper import load_case
from armtraj.planner.projection import RIDGE, Projector, stretched
from armtraj.trajectory import Guess, Trajectory


@pytest.fixture(scope="module")
def case1():
    problem = load_case(1)
    exact = solve(problem, starts=1)
    assert exact.status == "ok"
    ocp = MinTimeOCP(Structure.of(problem), OCPConfig(N=exact.n_intervals))
    return problem, exact, Projector(ocp)


def _dense_jacobian(projector: Projector, B: np.ndarray) -> np.ndarray:
    N, R, W = B.shape
    J = np.zeros((N * R, projector.n_free + 1))  # the last column collects pinned entries
    for k in range(N):
        J[k * R : (k + 1) * R, projector._columns[k]] += B[k]
    return J[:, :-1]


def test_banded_normal_equations_equal_the_dense_ones(case1):
    problem, exact, projector = case1
    ocp = projector.ocp
    X = ocp.nodes_from_knots(exact.q, exact.qd).T
    U = (exact.tau / np.asarray(problem.arm.torque_limit)).T
    B, factor = projector._linearise(X, U, exact.t_f)
    J = _dense_jacobian(projector, B)
    r = np.random.default_rng(0).normal(size=J.shape[0])
    want = J.T @ np.linalg.solve(J @ J.T + RIDGE * np.eye(J.shape[0]), r)
    np.testing.assert_allclose(projector._step(B, factor, r), want, rtol=1e-6, atol=1e-9)
    # only the first node of interval 0 and the last of interval N-1 are pinned
    assert (projector._columns == projector.n_free).sum() == 2 * 2 * ocp.n
    assert J.shape[1] == 2 * ocp.n * (ocp.K - 1) + ocp.n * ocp.N


def _trajectory(guess: Guess) -> Trajectory:
    N = len(guess.tau)
    t = np.linspace(0.0, guess.t_f, N + 1)
    return Trajectory(t=t, q=guess.q, qd=guess.qd, tau=guess.tau, status="ok", method="test")


@pytest.mark.parametrize("noise", [0.0, 1e-2])
def test_projection_makes_a_near_solution_dynamically_exact(case1, noise):
    # The exact knots (with their inner nodes interpolated) and a noisy copy: both must
    # converge onto the collocation equations, so the verifier's open-loop simulation of
    # the projected torques reaches the goal.
    problem, exact, projector = case1
    rng = np.random.default_rng(1)
    tau = exact.tau * (1 + noise * rng.normal(size=exact.tau.shape))
    guess = Guess(exact.t_f, exact.q, exact.qd, tau)
    projected, residual = projector.project(problem, stretched(guess, 1.003), 1.0, 8)
    assert residual < 1e-9
    assert np.allclose(projected.q[[0, -1]], [problem.start, problem.goal])
    assert np.max(np.abs(projected.q - exact.q)) < 0.05
    report = verify(problem, _trajectory(projected))
    assert report.goal_q_error <= 1e-3 and report.goal_qd_error <= 1e-2, report


def test_stretching_scales_speeds_and_torques():
    guess = Guess(1.0, np.ones((3, 2)), np.full((3, 2), 2.0), np.full((2, 2), 4.0))
    slow = stretched(guess, 2.0)
    assert slow.t_f == 2.0
    np.testing.assert_allclose(slow.qd, 1.0)
    np.testing.assert_allclose(slow.tau, 1.0)
    assert stretched(guess, 1.0) is guess
