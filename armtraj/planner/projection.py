"""Projection of a trajectory guess onto the collocation equations of the exact OCP.

The planner's retimed path satisfies the dynamics only approximately (it is sampled on a
different grid); the projection makes it dynamically exact, so that the verifier's open-loop
simulation of its torques reaches the goal. Unknowns are the collocation node states and the
torques, with t_f fixed and start and goal pinned; each Gauss-Newton step is the minimum-norm
correction ``dw = -J^T (J J^T)^-1 c(w)``.

The structure is exploited throughout: every interval's residual depends on its own nodes and
torque only, so J is assembled from dense per-interval blocks (one compiled call), J J^T is
block-tridiagonal and goes straight into LAPACK's banded storage, and a banded Cholesky
factor replaces a general sparse LU.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.linalg import lapack

from armtraj.arm import tool_velocity_np
from armtraj.codegen import BufferedFunction, compiled
from armtraj.ocp.transcription import MinTimeOCP
from armtraj.problem import Problem
from armtraj.trajectory import Guess

#: Residual (max abs) below which the projection has converged.
CONVERGED = 1e-11
#: Ridge added to J J^T: keeps a rank-deficient J (a stalled guess) factorable.
RIDGE = 1e-12


def stretched(guess: Guess, stretch: float) -> Guess:
    """The same path run ``stretch`` times slower: speeds / stretch, torques / stretch^2
    (exact without gravity, and close with it; the projection then makes it exact)."""
    if stretch == 1.0:
        return guess
    nodes = None
    if guess.nodes is not None:
        n = guess.q.shape[1]
        nodes = np.concatenate([guess.nodes[:, :n], guess.nodes[:, n:] / stretch], axis=1)
    return Guess(
        guess.t_f * stretch, guess.q, guess.qd / stretch, guess.tau / stretch**2, nodes=nodes
    )


def knot_speed_ratios(problem: Problem, guess: Guess) -> np.ndarray:
    """Each knot's speed against its limits (N + 1): the fastest joint's ratio to its limit,
    or the tool's to the tool-speed limit where that is higher."""
    ratio = np.max(np.abs(guess.qd) / np.asarray(problem.arm.velocity_limit), axis=1)
    if problem.tool_speed_limit is not None:
        tool = np.linalg.norm(tool_velocity_np(problem.arm, guess.q, guess.qd), axis=-1)
        ratio = np.maximum(ratio, tool / problem.tool_speed_limit)
    return ratio


class Projector:
    """Built once per arm (from any OCP of it); a projection step takes tenths of a ms."""

    def __init__(self, ocp: MinTimeOCP):
        self.ocp = ocp
        n, N, K, M = ocp.n, ocp.N, ocp.K, ocp.M
        nodes = ca.SX.sym("nodes", 2 * n, M + 1)
        u, h = ca.SX.sym("u", n), ca.SX.sym("h")
        r = ocp.collocation(nodes[:, 0], nodes[:, 1:M], nodes[:, M], u, h)
        block = ca.densify(ca.jacobian(r, ca.vertcat(ca.vec(nodes), u)))
        X, U, T = ca.MX.sym("X", 2 * n, K + 1), ca.MX.sym("U", n, N), ca.MX.sym("T")
        spans = [k * M + j for k in range(N) for j in range(M + 1)]
        args = (X[:, spans], U, ca.repmat(T / N, 1, N))
        residual = ca.Function("interval_residual", [nodes, u, h], [r]).map(N)(*args)
        blocks = ca.Function("interval_jacobian", [nodes, u, h], [block]).map(N)(*args)
        self._residual = BufferedFunction(
            compiled(ca.Function("projection_residual", [X, U, T], [residual]))
        )
        self._blocks = BufferedFunction(
            compiled(ca.Function("projection_blocks", [X, U, T], [blocks]))
        )
        self.rows, self.width = r.numel(), block.size2()
        self.n_free_x = 2 * n * (K - 1)
        self.n_free = self.n_free_x + n * N

        # Free column of every block entry: interval k's nodes kM..kM+M (all but the pinned
        # first and last node of the trajectory), then its torque; n_free marks a pinned one.
        node = (np.arange(N)[:, None] * M + np.arange(M + 1))[..., None]
        state_col = np.where(
            (node > 0) & (node < K), (node - 1) * 2 * n + np.arange(2 * n), self.n_free
        ).reshape(N, -1)
        torque_col = self.n_free_x + np.arange(N)[:, None] * n + np.arange(n)
        self._columns = np.concatenate([state_col, torque_col], axis=1)  # (N, width)
        self._free = (self._columns < self.n_free)[:, None, :]

        # J J^T in LAPACK's lower banded storage ab[i - j, j]: interval k's rows give the
        # diagonal block B_k B_k^T; intervals k and k+1 share node (k+1)M, whose columns give
        # the block below it.
        R = self.rows
        self.bandwidth = 2 * R - 1
        i, j = np.tril_indices(R)
        diag = (i - j) * (N * R) + np.arange(N)[:, None] * R + j
        a, b = np.meshgrid(np.arange(R), np.arange(R), indexing="ij")
        below = (R + a - b).ravel() * (N * R) + np.arange(N - 1)[:, None] * R + b.ravel()
        self._diag_at, self._tril = diag.ravel(), (i, j)
        self._below_at = below.ravel()
        self._shared_end = slice(2 * n * M, 2 * n * (M + 1))  # node M of interval k ...
        self._shared_start = slice(0, 2 * n)  # ... is node 0 of interval k + 1

    def _linearise(self, X: np.ndarray, U: np.ndarray, t_f: float):
        """The masked Jacobian blocks (N, rows, width) and the banded Cholesky factor of
        J J^T (None if it is not positive definite)."""
        N, R = U.shape[1], self.rows
        B = self._blocks(X, U, t_f).reshape(R, N, self.width).transpose(1, 0, 2)
        B = B * self._free
        ab = np.zeros((self.bandwidth + 1, N * R))
        flat = ab.reshape(-1)
        i, j = self._tril
        flat[self._diag_at] = np.matmul(B, B.transpose(0, 2, 1))[:, i, j].ravel()
        end, start = B[:-1, :, self._shared_end], B[1:, :, self._shared_start]
        flat[self._below_at] = np.matmul(start, end.transpose(0, 2, 1)).ravel()
        ab[0] += RIDGE
        factor, info = lapack.dpbtrf(ab, lower=1)
        return B, (factor if info == 0 else None)

    def _step(self, B: np.ndarray, factor: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The minimum-norm correction J^T (J J^T)^-1 r over the free unknowns."""
        y = lapack.dpbtrs(factor, r, lower=1)[0].reshape(B.shape[0], self.rows)
        per_block = np.einsum("krw,kr->kw", B, y)
        return np.bincount(
            self._columns.ravel(), weights=per_block.ravel(), minlength=self.n_free + 1
        )[: self.n_free]

    def project(
        self, problem: Problem, guess: Guess, stretch: float, iterations: int
    ) -> tuple[Guess, float]:
        """The guess, stretched in time by ``stretch``, projected by at most ``iterations``
        steps; and the largest collocation residual left."""
        ocp, n = self.ocp, self.ocp.n
        tau_max = np.asarray(problem.arm.torque_limit)
        guess = stretched(guess, stretch)
        t_f = guess.t_f
        X = ocp.nodes_of(guess).T  # (2n, K+1)
        X[:, 0] = np.concatenate([problem.start, np.zeros(n)])
        X[:, -1] = np.concatenate([problem.goal, np.zeros(n)])
        U = np.clip(guess.tau / tau_max, -1, 1).T
        B = factor = None
        size = previous = np.inf
        for step_count in range(iterations + 1):
            r = self._residual(X, U, t_f).ravel(order="F")
            size = float(np.max(np.abs(r)))
            # converged (e.g. a consistent trajectory stretched in time, without gravity), or
            # out of steps: the residual left is measured either way
            if size < CONVERGED or step_count == iterations:
                break
            if factor is None or size > 0.5 * previous:  # chord method: refactor on stalls
                B, factor = self._linearise(X, U, t_f)
                if factor is None:  # J J^T singular: a guess too far off to project
                    return guess, np.inf
            previous = size
            step = self._step(B, factor, r)
            X[:, 1:-1] -= step[: self.n_free_x].reshape(X.shape[1] - 2, 2 * n).T
            U = np.clip(U - step[self.n_free_x :].reshape(U.shape[1], n).T, -1, 1)
        knots = X[:, :: ocp.M].T
        return Guess(t_f, knots[:, :n], knots[:, n:], U.T * tau_max, nodes=X.T.copy()), size

    def project_within_limits(
        self, problem: Problem, guess: Guess, stretch: float, iterations: int, rounds: int
    ) -> Guess:
        """Project; where the torque limits stall the projection (a torque clipped at its
        limit leaves the dynamics unmet) or knot speeds exceed their limits (the tool's too),
        stretch t_f and project again (up to ``rounds`` times): speeds scale with 1 / t_f and
        torques roughly with 1 / t_f^2."""
        projected, residual = self.project(problem, guess, stretch, iterations)
        return self.within_limits(problem, projected, residual, iterations, rounds)

    def within_limits(
        self, problem: Problem, projected: Guess, residual: float, iterations: int, rounds: int
    ) -> Guess:
        """`project_within_limits`'s rounds on a projection already made (with the
        ``residual`` it left)."""
        for _ in range(rounds):
            ratio = float(np.max(knot_speed_ratios(problem, projected)))
            if residual > 1e-8:
                more = 1.01  # 2% torque headroom
            elif ratio > 1 - 1e-3:
                more = ratio / (1 - 1e-3)
            else:
                break
            projected, residual = self.project(problem, stretched(projected, more), 1.0, iterations)
        return projected
