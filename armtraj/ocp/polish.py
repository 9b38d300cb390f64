"""Polish: make a collocation solution hold under the verifier's open-loop simulation.

The OCP's Radau collocation integrates each interval to about 1e-7 and IPOPT solves its
equations to about 1e-8. On stable dynamics that is far inside the verifier's goal tolerance,
but unstable dynamics (an arm held up against gravity over a long motion) amplify it by many
orders of magnitude: the simulation of the torques drifts off, misses the goal or runs away.

`polish` removes that error where it arises, interval by interval (multiple shooting): with
the knots' states and the torques as unknowns, Newton's method drives every interval's
defect ``F(x_k, u_k) - x_{k+1}`` to zero, where ``F`` is the verifier's own integrator
(DOP853, rtol 1e-10) over the interval under constant torque; the start (the problem's) and
the end (the last knot: the OCP's goal node) are fixed at rest, the torques at their limits
stay there, and each step is the least-norm correction. Because no
interval integrates further than its own knot, no instability is amplified during the
Newton steps and the correction stays of the size of the collocation error (micro-radians):
speeds, obstacles and limits keep the margins the OCP gave them. The Jacobians come from a
few RK4 steps (cheap; they only steer Newton, the defects are measured with DOP853).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from armtraj.arm import Arm
from armtraj.check.verifier import flow
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

#: Newton iterations at most.
MAX_NEWTON = 8
#: Converged when every defect is below this (rad, rad/s) times max(1, |state|).
DEFECT_TOL = 1e-10
#: RK4 steps per interval for the Jacobians.
JACOBIAN_STEPS = 4


@lru_cache(maxsize=16)
def _step_jacobians(arm: Arm) -> ca.Function:
    """(x, u scaled, h) -> (A, B): Jacobians of a few RK4 steps over one interval."""
    n = arm.n
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)
    h = ca.SX.sym("h")
    tau = u * ca.DM(arm.torque_limit)
    dt = h / JACOBIAN_STEPS
    y = x
    for _ in range(JACOBIAN_STEPS):
        y = arm.model.rk4_step(y, tau, dt)
    return ca.Function("polish_jac", [x, u, h], [ca.jacobian(y, x), ca.jacobian(y, u)])


def polish(problem: Problem, traj: Trajectory) -> Trajectory | None:
    """``traj`` with knots and torques corrected so that the integrated torques connect
    start, every knot and goal (see the module docstring); None if Newton does not converge.

    The times stay, the status is the input's, ``extra["polish"]`` records the Newton
    iterations, the largest change of a knot state and of a scaled torque."""
    n, N = problem.arm.n, traj.n_intervals
    if N < 1:
        return None
    limit = np.asarray(problem.arm.torque_limit, float)
    t = np.asarray(traj.t, float)
    x = np.concatenate([traj.q, traj.qd], axis=1).copy()  # (N+1, 2n)
    x[0] = np.concatenate([problem.start, np.zeros(n)])
    x[-1, n:] = 0.0  # the end stays the last knot (the OCP's goal node), at rest
    x_in = x.copy()
    u = np.clip(np.asarray(traj.tau, float) / limit, -1.0, 1.0)
    u_in = u.copy()
    saturated = np.abs(u) >= 1.0 - 1e-9
    jac = _step_jacobians(problem.arm)
    nx = 2 * n
    for iteration in range(MAX_NEWTON + 1):
        try:
            ends = np.stack([flow(problem, x[k], u[k] * limit, t[k], t[k + 1]) for k in range(N)])
        except FloatingPointError:
            return None
        defect = ends - x[1:]  # (N, 2n)
        worst = float(np.max(np.abs(defect) / np.maximum(1.0, np.abs(x[1:]))))
        if worst <= DEFECT_TOL:
            break
        if iteration == MAX_NEWTON:
            return None
        # Linearised defects: A_k dx_k + B_k du_k - dx_{k+1} = -d_k (dx_0 = dx_N = 0).
        free_u = np.flatnonzero(~saturated.ravel())
        cols = nx * (N - 1) + len(free_u)
        J = np.zeros((nx * N, cols))
        u_col = np.full(n * N, -1)
        u_col[free_u] = nx * (N - 1) + np.arange(len(free_u))
        for k in range(N):
            A, B = (np.asarray(m) for m in jac(x[k], u[k], t[k + 1] - t[k]))
            rows = slice(nx * k, nx * (k + 1))
            if k > 0:
                J[rows, nx * (k - 1) : nx * k] = A
            if k < N - 1:
                J[rows, nx * k : nx * (k + 1)] = -np.eye(nx)
            for j in range(n):
                c = u_col[k * n + j]
                if c >= 0:
                    J[rows, c] = B[:, j]
        try:
            step = np.linalg.lstsq(J, -defect.ravel(), rcond=None)[0]
        except np.linalg.LinAlgError:  # a non-finite Jacobian: the state left the model
            return None
        x[1:N] += step[: nx * (N - 1)].reshape(N - 1, nx)
        flat = u.ravel()
        flat[free_u] += step[nx * (N - 1) :]
        u = flat.reshape(N, n)
        hit = np.abs(u) > 1.0
        u = np.clip(u, -1.0, 1.0)
        saturated |= hit
    info = {
        "iterations": iteration,
        "max_state_change": float(np.max(np.abs(x - x_in))),
        "max_torque_change": float(np.max(np.abs(u - u_in))),
    }
    return Trajectory(
        t=t,
        q=x[:, :n],
        qd=x[:, n:],
        tau=u * limit,
        status=traj.status,
        method=traj.method,
        solve_time_s=traj.solve_time_s,
        iterations=traj.iterations,
        message=traj.message,
        extra={**traj.extra, "polish": info},
    )
