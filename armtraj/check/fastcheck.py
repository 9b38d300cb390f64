"""A fast feasibility check for the planner's millisecond budget, stricter than `verify`.

Same physics and the same checks as the reference verifier, made cheap: the dynamics are
integrated by one compiled CasADi function (fixed-step RK4, ``substeps`` per interval, about
1e-9 accurate here), states between its nodes come from cubic Hermite interpolation on the
reference's own 21-point-per-interval grid, the body profile is sampled coarsely and measured
exactly wherever the arm comes near it, and every threshold is tightened by a margin that
covers those approximations.
`bench/bench_fastcheck.py` measures on thousands of trajectories that it never passes one the
reference rejects (DESIGN.md's condition for standing in for it).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from armtraj.arm import MOUNT_RADIUS, Arm, joint_positions_np, tool_velocity_np
from armtraj.check.tolerances import GOAL_Q_TOL, GOAL_QD_TOL, SPEED_RTOL, TORQUE_RTOL
from armtraj.codegen import BufferedFunction, compiled
from armtraj.geometry import body_gaps, circle_gaps
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


@dataclass(frozen=True)
class FastCheckConfig:
    """Integration steps, check grid and safety margins of the fast check."""

    substeps: int = 4  #: RK4 steps per interval
    points_per_interval: int = 21  #: check points per interval, as the reference
    body_samples: int = 13  #: coarse sample points per link for the body profile
    speed_margin: float = 2e-4  #: relative, taken off the reference's speed tolerance
    gap_margin: float = 2e-4  #: metres, required beyond the reference's zero gap
    body_margin: float = 1e-4  #: metres, required beyond the reference's zero body gap
    goal_margin: float = 0.8  #: fraction of the reference's terminal tolerances to allow


@dataclass(frozen=True)
class FastReport:
    feasible: bool
    reason: str
    speed_ratio: float
    circle_gap: float | None
    body_gap: float | None
    goal_q_error: float
    goal_qd_error: float


class FastChecker:
    """Built once per arm and grid size; ``check`` takes about a millisecond or two."""

    def __init__(self, arm: Arm, N: int, cfg: FastCheckConfig | None = None):
        self.arm, self.N = arm, N
        self.cfg = cfg or FastCheckConfig()
        n, S = arm.n, self.cfg.substeps
        model = arm.model
        x0 = ca.SX.sym("x0", 2 * n)
        tau = ca.SX.sym("tau", n)
        h = ca.SX.sym("h")
        x, nodes, slopes = x0, [], []
        for _ in range(S):
            k1 = model.ode(x, tau)
            k2 = model.ode(x + h / 2 * k1, tau)
            k3 = model.ode(x + h / 2 * k2, tau)
            k4 = model.ode(x + h * k3, tau)
            nodes.append(x)
            slopes.append(k1)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # Right-end slopes of each span use the interval's own torque (the torque jumps at knots).
        right = slopes[1:] + [model.ode(x, tau)]
        interval = ca.Function(
            "interval",
            [x0, tau, h],
            [x, ca.horzcat(*nodes), ca.horzcat(*slopes), ca.horzcat(*right)],
        )
        # The whole trajectory in one compiled call: a fold over intervals.
        X0, TAU, H = ca.MX.sym("X0", 2 * n), ca.MX.sym("TAU", n, N), ca.MX.sym("H", N)
        ends, nodes, left, right = interval.mapaccum(N)(X0, TAU, H.T / S)
        simulate = ca.Function(
            "check_simulate", [X0, TAU, H], [ca.horzcat(nodes, ends[:, -1]), left, right]
        )
        self._simulate = BufferedFunction(compiled(simulate))

    @cached_property
    def _hermite(self) -> np.ndarray:
        """Basis weights (4, P) for the check points inside one RK4 node span."""
        S, P = self.cfg.substeps, self.cfg.points_per_interval
        # check points per interval at fractions f in [0, 1]; node span j covers [j/S, (j+1)/S]
        f = np.linspace(0.0, 1.0, P)
        j = np.minimum((f * S).astype(int), S - 1)
        s = f * S - j
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2
        return j, np.stack([h00, h10, h01, h11])

    def dense_states(self, problem: Problem, traj: Trajectory) -> np.ndarray:
        """States on the reference's check grid: (N * P, 2n)."""
        n, S = self.arm.n, self.cfg.substeps
        x0 = np.concatenate([problem.start, np.zeros(n)])
        dt = np.diff(traj.t)
        nodes, left, right = (a.T for a in self._simulate(x0, traj.tau.T, dt))
        j, w = self._hermite
        k = np.arange(self.N)[:, None]
        a = k * S + j[None, :]  # node index at the left of each check point, (N, P)
        span = (dt / S)[:, None, None]
        xa, xb = nodes[a], nodes[a + 1]
        da, db = left[a] * span, right[a] * span
        w = w[:, None, :, None]
        dense = w[0] * xa + w[1] * da + w[2] * xb + w[3] * db
        return dense.reshape(-1, 2 * n)

    def check(self, problem: Problem, traj: Trajectory) -> FastReport:
        cfg, arm, n = self.cfg, self.arm, self.arm.n
        if traj.n_intervals != self.N or not np.all(np.isfinite(traj.tau)):
            return FastReport(
                False, "not on the checker's grid", np.nan, None, None, np.nan, np.nan
            )
        states = self.dense_states(problem, traj)
        if not np.all(np.isfinite(states)):
            return FastReport(False, "simulation diverged", np.nan, None, None, np.nan, np.nan)
        q, qd = states[:, :n], states[:, n:]
        fails = []
        if np.max(np.abs(traj.tau) / np.asarray(arm.torque_limit)) > 1 + TORQUE_RTOL:
            fails.append("torque")
        speed = float(np.max(np.abs(qd) / np.asarray(arm.velocity_limit)))
        if speed > 1 + SPEED_RTOL - cfg.speed_margin:
            fails.append("speed")
        if problem.tool_speed_limit is not None:
            v = np.linalg.norm(tool_velocity_np(arm, q, qd), axis=-1).max()
            if v / problem.tool_speed_limit > 1 + SPEED_RTOL - cfg.speed_margin:
                fails.append("tool speed")
        circle_gap = None
        if problem.circles:
            circle_gap = float(circle_gaps(arm, q, problem.circles_array).min())
            if circle_gap < cfg.gap_margin:
                fails.append("circle")
        body_gap = None
        if problem.body is not None:
            body_gap = sampled_body_gap(arm, q, problem, cfg.body_samples)
            if body_gap < cfg.body_margin:
                fails.append("body")
        if problem.arm.joint_limits is not None:  # the task's own, not the checker's arm's
            lo, hi = np.asarray(problem.arm.joint_limits).T
            if np.min(np.minimum(q - lo, hi - q)) < 0:
                fails.append("joint limits")
        gq = float(np.max(np.abs(q[-1] - np.asarray(problem.goal))))
        gqd = float(np.max(np.abs(qd[-1])))
        if gq > cfg.goal_margin * GOAL_Q_TOL or gqd > cfg.goal_margin * GOAL_QD_TOL:
            fails.append("goal")
        return FastReport(not fails, ", ".join(fails), speed, circle_gap, body_gap, gq, gqd)


def sampled_body_gap(arm: Arm, q: np.ndarray, problem: Problem, samples: int) -> float:
    """Min height of the links over the body profile (mount exempt), exact where it matters.

    A coarse pass samples each link at ``samples`` points (and where it crosses the ends of
    the profile's range); poses whose coarse gap is within ``_NEAR`` of the body, where the
    chord error between samples could matter, are measured exactly by `body_gaps`.
    """
    body = problem.body
    p = joint_positions_np(arm, q)  # (T, n+1, 2)
    a, b = p[:, :-1].copy(), p[:, 1:]
    a[:, 0] = (b[:, 0] - a[:, 0]) / arm.lengths[0] * MOUNT_RADIUS
    lo, hi = body.x_range
    # Links well above the profile under them, or beside its x range, need no sampling: a
    # straight link's lowest point is an end, so min(y) - (the profile's maximum under the
    # link) is a lower bound of its gap.
    x0, x1 = np.minimum(a[..., 0], b[..., 0]), np.maximum(a[..., 0], b[..., 0])
    above = np.minimum(a[..., 1], b[..., 1]) - body.max_height_between(x0, x1)
    beside = (x1 < lo) | (x0 > hi)
    gap = np.where(beside, np.inf, above)  # (T, n)
    rows = np.flatnonzero(~((above > _NEAR) | beside).all(axis=1))
    if not len(rows):
        return float(gap.min())
    a, b = a[rows], b[rows]
    s = np.linspace(0.0, 1.0, samples)[:, None]
    pts = a[:, :, None, :] + s * (b - a)[:, :, None, :]  # (R, n, S, 2)
    dx = (b - a)[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s_edge = np.stack([(lo - a[..., 0]) / dx, (hi - a[..., 0]) / dx], axis=-1)
    s_edge = np.where(np.isfinite(s_edge), np.clip(s_edge, 0.0, 1.0), 0.0)
    edge = a[:, :, None, :] + s_edge[..., None] * (b - a)[:, :, None, :]
    pts = np.concatenate([pts, edge], axis=2)
    x, y = pts[..., 0], pts[..., 1]
    inside = (x >= lo - 1e-12) & (x <= hi + 1e-12)
    coarse = np.where(inside, y - body.height(np.clip(x, lo, hi)), np.inf).min(axis=-1)
    near = np.flatnonzero((coarse < _NEAR).any(axis=1))
    if len(near):
        coarse[near] = body_gaps(arm, q[rows[near]], body)
    gap[rows] = coarse
    return float(gap.min())


#: Coarse body gaps below this (m) are recomputed exactly: it bounds the chord error of
#: 13 samples on a 0.13 m link against the HERA profile's curvature (max |p''| ~ 140 1/m).
_NEAR = 0.003
