"""Path optimisation: a hypothesis' spline moved to shorten its own time-optimal timing.

The projection keeps a path's geometry and retimes it optimally, so what `project` loses to
the exact optimum is the path's shape: on the benchmark's slow tail the network's best path
retimes 5-10% slower than the optimum's own path, which the same stages plan to within 2%.
So the fastest hypotheses' paths are improved first, as paths: their free spline
coefficients c minimise

    J(c) = T(c) + rho * sum over samples of max(0, clearance - gap(c))^2,

where T is the time-optimal timing of the path (`retime.reachable_profile_function`, on a
grid equally spaced in the spline parameter, which CasADi differentiates through its
eliminations) and the penalty keeps the circles', the body's and the joint limits' margins at
a few dozen samples. One compiled function gives J and its gradient (reverse mode), and
L-BFGS takes at most twenty evaluations of it. The optimised path is one more hypothesis:
it is cleared, retimed and projected by the planner's own stages and judged by the check like any
other, so a path the optimiser made worse (its grid and penalty are not the retiming's and
the clearing's) is just slower and loses. Where the last iterate comes past the clearance,
the lowest iterate that kept it is returned too (`Optimised.keeping`): near a stretched arm
the clearing takes the last millimetre back only by bending the elbow far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline

from armtraj.arm import MOUNT_RADIUS, Arm
from armtraj.codegen import BufferedFunction, compiled
from armtraj.geometry import Body
from armtraj.ocp.transcription import soft_body_height
from armtraj.planner.path import _clamped_knots, link_circle_gaps
from armtraj.planner.retime import (
    RetimeConfig,
    path_terms_function,
    reachable_profile_function,
)
from armtraj.problem import Problem

#: A joint without limits: the penalty's bounds, far outside any motion.
UNBOUNDED = 1e3


@dataclass(frozen=True)
class PathOptConfig:
    """The path optimiser's objective and budget."""

    #: evaluations of the objective and its gradient per path, at most (L-BFGS stops
    #: earlier at a stationary point, a line search that finds nothing lower or a small
    #: gain): 10 left the benchmark's worst task at +6.5%, 20 at +3.2%
    evaluations: int = 20
    #: intervals of the timing's grid, equally spaced in the spline parameter: the retiming's
    #: (`RetimeConfig.grid`); on 50, paper case 3's optimised path retimed slower than the
    #: optimiser saw it, +1.3% over the optimum against +0.65%
    grid: int = 100
    samples: int = 64  #: path samples the clearance and joint-limit penalty looks at
    body_points: int = 5  #: points per link checked against the body at each sample
    penalty: float = 3e3  #: s per m^2 of clearance (or rad^2 of joint limit) short
    #: m (rad) beyond the clearance (joint-limit backoff) the penalty asks for: the clearing's
    #: tolerance, so that a clearing after the optimiser need not move the path
    margin: float = 0.0005
    #: m (rad) past the clearance (a joint limit) at which `Optimised.keeping` is kept: the
    #: clearing's tolerance, within which it leaves a path as it is
    tolerance: float = 0.0005
    first_step: float = 0.05  #: rad, the largest coefficient change of the first step
    #: stop once a step lowers J by less than this fraction of its start: most paths are
    #: near an optimum already, and two or three evaluations say so (0.002 stopped a fresh
    #: task's path at +5.4%: a small step came before larger ones)
    progress: float = 0.001
    memory: int = 8  #: L-BFGS correction pairs kept

    def __post_init__(self) -> None:
        if self.evaluations < 0 or self.grid < 2 or self.samples < 2 or self.body_points < 2:
            raise ValueError("PathOptConfig: evaluations >= 0, grid, samples, body_points >= 2")
        if not (self.penalty > 0 and self.first_step > 0) or self.memory < 1 or self.progress < 0:
            raise ValueError("PathOptConfig: penalty, first_step, memory positive, progress >= 0")
        if self.margin < 0 or self.tolerance < 0:
            raise ValueError("PathOptConfig: margin and tolerance must be >= 0")


class PathOptimiser:
    """Built once per arm, circle count and body (the objective is compiled: seconds, once
    per machine); `optimise` takes a path of `fit_path`'s form."""

    def __init__(
        self,
        arm: Arm,
        circles: int,
        body: Body | None,
        coefficients: int,
        config: PathOptConfig | None = None,
        retime: RetimeConfig | None = None,
    ):
        self.arm, self.circles, self.body = arm, circles, body
        self.coefficients = coefficients
        self.config = config or PathOptConfig()
        self.retime = retime or RetimeConfig()

    @cached_property
    def _objective(self) -> BufferedFunction:
        return BufferedFunction(compiled(self._objective_function()))

    def optimise(self, problem: Problem, path: BSpline) -> Optimised:
        """`Optimised`: ``path`` with its free coefficients moved to lower `J` (the ends
        stay pinned), or ``path`` itself where the optimiser has no evaluations or finds
        nothing lower."""
        cfg, m, n = self.config, self.coefficients, self.arm.n
        if cfg.evaluations == 0 or len(path.c) != m:
            return Optimised(path, math.inf)
        ctrl = np.array(path.c, float)
        if problem.arm.joint_limits is not None:
            lo, hi = np.asarray(problem.arm.joint_limits, float).T
        else:
            lo, hi = np.full(n, -UNBOUNDED), np.full(n, UNBOUNDED)
        q_lo, q_hi = lo + cfg.margin, hi - cfg.margin
        tool = problem.tool_speed_limit
        params = (
            ctrl[0],
            ctrl[-1],
            np.asarray(problem.circles_array, float).reshape(-1, 3).T,
            problem.clearance + cfg.margin,
            q_lo,
            q_hi,
            UNBOUNDED if tool is None else tool * (1 - self.retime.speed_margin),
        )
        objective = self._objective

        def evaluate(z: np.ndarray) -> _Evaluation:
            value, gradient, duration, worst = objective(z.reshape(m - 4, n), *params)
            # how far the samples come past the clearance or a limit (< 0: short of it)
            past = float(worst.item()) - cfg.margin
            return _Evaluation(
                z, float(value.item()), gradient.ravel(), float(duration.item()), past
            )

        start, last, kept = _lbfgs(evaluate, ctrl[2 : m - 2].ravel(), cfg)
        if not (np.isfinite(start.value) and last.value < start.value):
            return Optimised(path, math.inf)
        # The penalty is soft; the joint limits are kept hard by the spline's convex hull:
        # no coefficient goes further past a limit than it was (with the margin)
        free = ctrl[2 : m - 2]

        def spline(z: np.ndarray) -> BSpline:
            coefficients = ctrl.copy()
            coefficients[2 : m - 2] = np.clip(
                z.reshape(m - 4, n), np.minimum(free, q_lo), np.maximum(free, q_hi)
            )
            return BSpline(path.t, coefficients, 3)

        keeping = None
        if last.past > cfg.tolerance and kept is not None and kept is not start:
            keeping = spline(kept.z)
        return Optimised(spline(last.z), last.duration, keeping)

    def _objective_function(self) -> ca.Function:
        """``(c, q_start, q_goal, circles, clearance, q_lo, q_hi, tool_limit) -> (J, dJ/dc,
        T, the samples' largest shortfall of the clearance or a joint limit)``."""
        arm, cfg, m, n = self.arm, self.config, self.coefficients, self.arm.n
        c = ca.MX.sym("c", m - 4, n)
        q_start, q_goal = ca.MX.sym("q_start", n), ca.MX.sym("q_goal", n)
        circles = ca.MX.sym("circles", 3, self.circles)
        clearance = ca.MX.sym("clearance")
        q_lo, q_hi = ca.MX.sym("q_lo", n), ca.MX.sym("q_hi", n)
        tool_limit = ca.MX.sym("tool_limit")
        ctrl = ca.vertcat(q_start.T, q_start.T, c, q_goal.T, q_goal.T)
        basis = BSpline(_clamped_knots(m), np.eye(m), 3)

        # The timing: the retiming's reachability passes on a grid in the spline parameter
        # (at both rests q' = 0, and sdot^2 is bounded by the torques alone).
        G = cfg.grid
        s = np.linspace(0.0, 1.0, G + 1)
        q, dq, ddq = (ca.mtimes(basis(s, k), ctrl).T for k in range(3))  # n x (G + 1)
        a, b, g, tool2 = path_terms_function(arm).map(G + 1)(q, dq, ddq)
        vmax = np.asarray(arm.velocity_limit) * (1 - self.retime.speed_margin)
        x_max = tool_limit**2 / ca.fmax(tool2, 1e-12)
        for j in range(n):
            x_max = ca.fmin(x_max, vmax[j] ** 2 / ca.fmax(dq[j, :] ** 2, 1e-12))
        rests = np.ones((1, G + 1))
        rests[0, [0, -1]] = 0.0
        tau_hi = np.outer(np.asarray(arm.torque_limit) * (1 - self.retime.torque_margin), s**0)
        profile = reachable_profile_function(n, G + 1)
        x, _ = profile(a, b, g, ca.fmin(x_max, 1e12) * rests, np.full((1, G), 1.0 / G), tau_hi)
        speed = ca.sqrt(ca.fmax(x, 1e-14))  # sqrt's derivative is finite at the rests
        duration = ca.sum2(2.0 / G / (speed[:, :-1] + speed[:, 1:]))

        # The margins at the samples: circles, body, joint limits.
        pose = ca.SX.sym("pose", n)
        obstacles = ca.SX.sym("obstacles", 3, self.circles)
        keep, lo, hi = ca.SX.sym("keep"), ca.SX.sym("lo", n), ca.SX.sym("hi", n)
        joints = arm.model.joint_positions(pose)
        gaps = link_circle_gaps(joints, obstacles)  # link-major
        for i in range(n):
            if self.body is not None:
                p0, p1 = joints[:, i], joints[:, i + 1]
                if i == 0:  # link 1 starts at the mount's edge, as in the OCP
                    p0 = p0 + (p1 - p0) * (MOUNT_RADIUS / arm.lengths[0])
                for t in np.linspace(0.0, 1.0, cfg.body_points):
                    point = p0 + t * (p1 - p0)
                    gaps.append(point[1] - soft_body_height(self.body, point[0]))
        short = ca.vertcat(*[keep - gap for gap in gaps], lo - pose, pose - hi)  # > 0: short
        shortfall = ca.Function(
            "shortfall",
            [pose, obstacles, keep, lo, hi],
            [ca.sumsqr(ca.fmax(short, 0)), ca.mmax(short)],
        )
        samples = ca.mtimes(basis(np.linspace(0.0, 1.0, cfg.samples)), ctrl).T
        squares, worst = shortfall.map(cfg.samples)(samples, circles, clearance, q_lo, q_hi)

        J = duration + cfg.penalty * ca.sum2(squares)
        inputs = [c, q_start, q_goal, circles, clearance, q_lo, q_hi, tool_limit]
        outputs = [J, ca.densify(ca.gradient(J, c)), duration, ca.mmax(worst)]
        return ca.Function("path_objective", inputs, outputs)


@dataclass(frozen=True)
class Optimised:
    """What `PathOptimiser.optimise` found."""

    path: BSpline  #: the last iterate (the start itself where nothing was lower)
    duration: float  #: its timing on the optimiser's grid (s; inf where it is the start)
    #: where ``path`` comes past the clearance by more than the tolerance at the samples:
    #: the lowest iterate that did not (None: no such iterate besides the start). Near a
    #: stretched arm the clearing can take a millimetre back only by bending the elbow
    #: far, and that iterate is then the faster path.
    keeping: BSpline | None = None


@dataclass(frozen=True)
class _Evaluation:
    z: np.ndarray  #: the free coefficients
    value: float  #: J
    gradient: np.ndarray
    duration: float  #: J's timing term
    past: float  #: how far the samples come past the clearance (or a joint limit)


def _lbfgs(evaluate, z: np.ndarray, cfg: PathOptConfig):
    """L-BFGS with a backtracking (Armijo) line search, for at most ``cfg.evaluations``
    evaluations: the start's, the last accepted iterate's and the lowest accepted one's
    (the start included) that comes no further past the clearance than ``cfg.tolerance``
    (None if none) `_Evaluation`. Written out rather than SciPy's L-BFGS-B: on 24
    variables its per-call overhead was as large as the objective's evaluations, and its
    BLAS threads doubled the process time."""
    start = current = evaluate(z)
    kept = start if start.past <= cfg.tolerance else None
    evaluations = 1
    steps: list[tuple[np.ndarray, np.ndarray, float]] = []  # (s, y, 1 / y.s)
    while (
        evaluations < cfg.evaluations
        and np.isfinite(current.value)
        and np.all(np.isfinite(current.gradient))
    ):
        direction = -current.gradient
        alphas = []
        for s, y, rho in reversed(steps):  # the two-loop recursion
            alpha = rho * (s @ direction)
            direction = direction - alpha * y
            alphas.append(alpha)
        if steps:
            s, y, rho = steps[-1]
            direction = direction / (rho * (y @ y))
            for (s, y, rho), alpha in zip(steps, reversed(alphas), strict=True):
                direction = direction + (alpha - rho * (y @ direction)) * s
        else:
            largest = float(np.max(np.abs(direction)))
            if largest == 0.0:
                break  # stationary
            direction = direction * (cfg.first_step / largest)
        slope = float(current.gradient @ direction)
        if not slope < 0:  # not a descent direction: start the memory afresh
            steps.clear()
            continue
        t, trial = 1.0, None
        while evaluations < cfg.evaluations:
            trial = evaluate(current.z + t * direction)
            evaluations += 1
            if trial.value <= current.value + 1e-4 * t * slope:
                break
            trial, t = None, t * 0.5
        if trial is None:
            break
        s, y = t * direction, trial.gradient - current.gradient
        if y @ s > 1e-12:
            steps = (steps + [(s, y, 1.0 / float(y @ s))])[-cfg.memory :]
        gain = current.value - trial.value
        current = trial
        if trial.past <= cfg.tolerance:
            kept = trial  # the values only go down: the lowest so far
        if gain < cfg.progress * abs(start.value):
            break
    return start, current, kept
