"""The reference verifier: what "feasible" means everywhere in armtraj (DESIGN.md).

It ignores the trajectory's own states: it starts at rest at the problem's start, applies
the piecewise-constant torques, integrates the continuous dynamics interval by interval with
an adaptive 8th-order Runge-Kutta (DOP853, rtol 1e-10) and checks every limit and obstacle
on a dense grid with exact geometry.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.integrate import solve_ivp

from armtraj.arm import tool_velocity_np
from armtraj.check.tolerances import GOAL_Q_TOL, GOAL_QD_TOL, SPEED_RTOL, TORQUE_RTOL
from armtraj.geometry import body_gaps, circle_gaps
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


@dataclass(frozen=True)
class VerifyConfig:
    """Integration accuracy and density of the check grid."""

    rtol: float = 1e-10  #: relative tolerance of the adaptive integrator (<= 1e-9)
    atol: float = 1e-10  #: absolute tolerance
    points_per_interval: int = 21  #: check points per interval, end points included (>= 20)
    runaway_ratio: float = 50.0  #: |qd| / limit at which the simulation stops: infeasible anyway

    def __post_init__(self) -> None:
        if self.rtol > 1e-9:
            raise ValueError("VerifyConfig.rtol: DESIGN.md requires 1e-9 or tighter")
        if self.points_per_interval < 20:
            raise ValueError("VerifyConfig.points_per_interval: at least 20")


@dataclass(frozen=True)
class VerifyReport:
    """Worst ratios (<= 1 is within limits) and gaps (>= 0 is clear) over the dense grid."""

    feasible: bool
    reason: str  #: "" when feasible, else the failed checks
    t_f: float
    torque_ratio: float  #: max |tau| / limit
    speed_ratio: float  #: max |qd| / limit between knots too
    tool_speed_ratio: float | None  #: max tool speed / limit, if a limit is set
    circle_gap: float | None  #: min segment-to-centre distance minus radius (m)
    body_gap: float | None  #: min height of the arm over the body profile (m)
    joint_limit_gap: float | None  #: min distance to a joint limit (rad), negative if violated
    goal_q_error: float  #: max |q(t_f) - goal| (rad)
    goal_qd_error: float  #: max |qd(t_f)| (rad/s)

    def to_dict(self) -> dict:
        return asdict(self)


def simulate(problem: Problem, traj: Trajectory, cfg: VerifyConfig | None = None):
    """Integrate the dynamics under the trajectory's torques: dense times and states."""
    cfg = cfg or VerifyConfig()
    model = problem.arm.model
    n = problem.arm.n
    vmax = np.asarray(problem.arm.velocity_limit, float)
    x = np.concatenate([np.asarray(problem.start, float), np.zeros(n)])
    times, states = [], []
    for k in range(traj.n_intervals):
        t0, t1 = traj.t[k], traj.t[k + 1]
        grid = np.linspace(t0, t1, cfg.points_per_interval)
        tau = traj.tau[k]
        sol = solve_ivp(
            lambda _t, s, tau=tau: np.asarray(model.ode(s, tau)).ravel(),
            (t0, t1),
            x,
            method="DOP853",
            t_eval=grid,
            rtol=cfg.rtol,
            atol=cfg.atol,
        )
        if not sol.success or sol.y.shape[1] != len(grid):
            raise FloatingPointError(f"integration failed in interval {k}: {sol.message}")
        times.append(grid)
        states.append(sol.y.T)
        x = sol.y[:, -1]
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"state diverged in interval {k}")
        # A runaway arm is infeasible whatever follows, and integrating it to rtol 1e-10
        # would take minutes.
        if np.max(np.abs(x[n:]) / vmax) > cfg.runaway_ratio:
            raise FloatingPointError(
                f"speed ran away in interval {k} (over {cfg.runaway_ratio:g}x the limit)"
            )
    return np.concatenate(times), np.concatenate(states)


def verify(problem: Problem, traj: Trajectory, cfg: VerifyConfig | None = None) -> VerifyReport:
    """Check a trajectory against the problem in continuous time (see module docstring)."""
    n = problem.arm.n
    nan = float("nan")
    structural = _structural_problem(problem, traj)
    if structural:
        return VerifyReport(
            False,
            structural,
            traj.t_f if len(traj.t) else nan,
            nan,
            nan,
            None,
            None,
            None,
            None,
            nan,
            nan,
        )
    try:
        _, states = simulate(problem, traj, cfg)
    except FloatingPointError as err:
        return VerifyReport(
            False, f"simulation: {err}", traj.t_f, nan, nan, None, None, None, None, nan, nan
        )
    q, qd = states[:, :n], states[:, n:]
    arm = problem.arm
    torque_ratio = float(np.max(np.abs(traj.tau) / np.asarray(arm.torque_limit)))
    speed_ratio = float(np.max(np.abs(qd) / np.asarray(arm.velocity_limit)))
    tool_ratio = None
    if problem.tool_speed_limit is not None:
        v = np.linalg.norm(tool_velocity_np(arm, q, qd), axis=-1)
        tool_ratio = float(np.max(v) / problem.tool_speed_limit)
    circle_gap = None
    if problem.circles:
        circle_gap = float(circle_gaps(arm, q, problem.circles_array).min())
    body_gap = None
    if problem.body is not None:
        body_gap = float(np.min(body_gaps(arm, q, problem.body)))
        body_gap = body_gap if np.isfinite(body_gap) else None
    joint_gap = None
    if arm.joint_limits is not None:
        lo, hi = np.asarray(arm.joint_limits).T
        joint_gap = float(np.min(np.minimum(q - lo, hi - q)))
    goal_q = float(np.max(np.abs(q[-1] - np.asarray(problem.goal))))
    goal_qd = float(np.max(np.abs(qd[-1])))

    failures = []
    if torque_ratio > 1 + TORQUE_RTOL:
        failures.append(f"torque {torque_ratio:.6f} x limit")
    if speed_ratio > 1 + SPEED_RTOL:
        failures.append(f"joint speed {speed_ratio:.5f} x limit")
    if tool_ratio is not None and tool_ratio > 1 + SPEED_RTOL:
        failures.append(f"tool speed {tool_ratio:.5f} x limit")
    if circle_gap is not None and circle_gap < 0:
        failures.append(f"circle penetration {-circle_gap:.5f} m")
    if body_gap is not None and body_gap < 0:
        failures.append(f"body penetration {-body_gap:.5f} m")
    if joint_gap is not None and joint_gap < 0:
        failures.append(f"joint limit exceeded by {-joint_gap:.5f} rad")
    if goal_q > GOAL_Q_TOL:
        failures.append(f"goal position error {goal_q:.2e} rad")
    if goal_qd > GOAL_QD_TOL:
        failures.append(f"goal speed error {goal_qd:.2e} rad/s")
    return VerifyReport(
        feasible=not failures,
        reason="; ".join(failures),
        t_f=traj.t_f,
        torque_ratio=torque_ratio,
        speed_ratio=speed_ratio,
        tool_speed_ratio=tool_ratio,
        circle_gap=circle_gap,
        body_gap=body_gap,
        joint_limit_gap=joint_gap,
        goal_q_error=goal_q,
        goal_qd_error=goal_qd,
    )


def _structural_problem(problem: Problem, traj: Trajectory) -> str:
    """Why the trajectory cannot even be simulated, or ''."""
    n = problem.arm.n
    if traj.n_intervals == 0:
        return f"no trajectory (status {traj.status}: {traj.message})".strip()
    if traj.tau.shape[1] != n:
        return f"tau has {traj.tau.shape[1]} columns, the arm has {n} joints"
    if len(traj.t) != traj.n_intervals + 1 or np.any(np.diff(traj.t) <= 0) or traj.t[0] != 0:
        return "t must have N+1 strictly increasing knot times from 0"
    if not np.all(np.isfinite(traj.tau)):
        return "tau is not finite"
    return ""
