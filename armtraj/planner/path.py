"""Smooth collision-free paths from a predicted trajectory.

The planner keeps the network's *path* and recomputes its timing (`armtraj.retime`). Here the
path is made fit for that: a clamped cubic B-spline fitted to the predicted knots (the raw
knots carry noise of a few centiradians, and a path through them would wiggle and lose time
at every wiggle), pushed out of the circles it cuts by a few Gauss-Newton steps on its
coefficients, and reparametrised by arc length for the retiming.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline

from armtraj.arm import Arm, joint_positions_np
from armtraj.codegen import BufferedFunction, compiled
from armtraj.geometry import (
    Body,
    body_gaps,
    body_gaps_below,
    body_gaps_with_gradient,
    circle_gaps,
)
from armtraj.trajectory import Guess


@dataclass(frozen=True)
class PathConfig:
    """How a predicted trajectory becomes a path."""

    coefficients: int = 16  #: B-spline coefficients per joint
    speed_weight: float = 0.5  #: weight of the predicted speeds against the angles in the fit
    clear_samples: int = 64  #: path samples checked against the circles
    clear_iterations: int = 16  #: Gauss-Newton steps pushing the path out of circles
    #: m: a path within this of the task's clearance is left as it is (the exact OCP, which
    #: keeps the clearance at its knots, dips about as far between them); one that is not is
    #: pushed out to the clearance
    clear_tolerance: float = 0.0005
    clear_step: float = 0.3  #: rad, largest change of a coefficient per step
    #: weight of the coefficients' own size against their second differences in the push:
    #: small, so that a path moves as a smooth bend, not a bump (a bump's curvature costs
    #: far more time than the detour: +30% on the paper's case 2 from a 3 mm bump)
    clear_stiffness: float = 0.01

    def __post_init__(self) -> None:
        if self.coefficients < 5:
            raise ValueError("PathConfig.coefficients: at least 5")
        if self.clear_samples < 2 or self.clear_iterations < 0 or self.clear_tolerance < 0:
            raise ValueError("PathConfig: samples >= 2, iterations and tolerance >= 0")
        if not self.clear_stiffness > 0:
            raise ValueError("PathConfig.clear_stiffness: must be positive")


def fit_path(guess: Guess, config: PathConfig) -> BSpline:
    """A clamped cubic B-spline q(s), s in [0, 1] the prediction's normalised time, fitted by
    least squares to the knot angles and (scaled) speeds and pinned at rest at both ends."""
    return fit_paths([guess], config)[0]


def fit_paths(guesses: list[Guess], config: PathConfig) -> list[BSpline]:
    """`fit_path` of several guesses on the same grid, in one product with the shared
    least-squares operator."""
    q = np.stack([np.asarray(g.q, float) for g in guesses], axis=1)  # (N + 1, K, n)
    qd = np.stack([g.t_f * np.asarray(g.qd, float) for g in guesses], axis=1)
    m = config.coefficients
    knots, B0, B1, solve = _fit_operator(len(q), m, config.speed_weight)
    ctrl = np.zeros((m,) + q.shape[1:])
    ctrl[:2], ctrl[-2:] = q[0], q[-1]  # equal end pairs: zero slope at both rests
    w = config.speed_weight
    rhs = np.concatenate([q - np.tensordot(B0, ctrl, 1), w * (qd - np.tensordot(B1, ctrl, 1))])
    ctrl[2 : m - 2] = np.tensordot(solve, rhs, 1)
    return [BSpline(knots, ctrl[:, k], 3) for k in range(len(guesses))]


def line_path(start: np.ndarray, goal: np.ndarray, config: PathConfig) -> BSpline:
    """The straight joint-space line from start to goal as a path of `fit_path`'s form (its
    coefficients on the line, two equal at each end: at rest there)."""
    m = config.coefficients
    w = np.concatenate([[0.0, 0.0], np.linspace(0.0, 1.0, m - 2)[1:-1], [1.0, 1.0]])
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    return BSpline(_clamped_knots(m), start + w[:, None] * (goal - start), 3)


def tool_line_path(
    arm: Arm, start: np.ndarray, goal: np.ndarray, config: PathConfig, samples: int = 51
) -> BSpline | None:
    """A 2-link arm's path along which the tool moves on the straight segment from its start
    to its goal position, the elbow bent to one side throughout, as a path of `fit_path`'s
    form: where the tool's speed limit binds, the motion's time is about the tool's path
    length over its limit, least on that segment. None for other arms, where start and goal
    bend the elbow to opposite sides, or where the segment leaves the arm's reach."""
    if arm.n != 2:
        return None
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    side = np.sign(np.sin(start[1])) or np.sign(np.sin(goal[1])) or 1.0
    if np.sign(np.sin(goal[1])) not in (0.0, side):
        return None
    l1, l2 = arm.lengths
    ends = joint_positions_np(arm, np.stack([start, goal]))[:, -1]
    s = np.linspace(0.0, 1.0, samples)[:, None]
    x, y = ((1 - s) * ends[0] + s * ends[1]).T
    cos2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    if np.any(np.abs(cos2) > 1 + 1e-9):
        return None
    q2 = side * np.arccos(np.clip(cos2, -1.0, 1.0))
    q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    q = np.unwrap(np.stack([q1, q2], axis=1), axis=0)
    q += 2 * np.pi * np.round((start - q[0]) / (2 * np.pi))  # the start's own turn
    if np.max(np.abs(q[-1] - goal)) > 1e-6 or np.max(np.abs(q[0] - start)) > 1e-6:
        return None  # the segment's joint path ends a turn away from the goal
    q[0], q[-1] = start, goal
    guess = Guess(t_f=1.0, q=q, qd=np.gradient(q, s[:, 0], axis=0), tau=np.zeros((samples - 1, 2)))
    return fit_path(guess, config)


def _clamped_knots(m: int) -> np.ndarray:
    """The knot vector of a clamped cubic B-spline with ``m`` coefficients on [0, 1]."""
    return np.concatenate([[0.0] * 3, np.linspace(0.0, 1.0, m - 2), [1.0] * 3])


@lru_cache(maxsize=16)
def _fit_operator(samples: int, m: int, speed_weight: float):
    """The fit's fixed parts for ``samples`` knots and ``m`` coefficients: the knot vector,
    the basis and its derivative at the samples, and the least-squares solution operator of
    the free coefficients (the design matrix does not depend on the prediction)."""
    s = np.linspace(0.0, 1.0, samples)
    knots = _clamped_knots(m)
    basis = BSpline(knots, np.eye(m), 3)
    B0, B1 = basis(s), basis(s, 1)
    free = slice(2, m - 2)
    solve = np.linalg.pinv(np.concatenate([B0[:, free], speed_weight * B1[:, free]]))
    for a in (knots, B0, B1, solve):
        a.flags.writeable = False
    return knots, B0, B1, solve


def clear_path(
    path: BSpline,
    arm: Arm,
    circles: np.ndarray,
    clearance: float | np.ndarray,
    config: PathConfig,
    body: Body | None = None,
) -> BSpline:
    """The path with its interior coefficients moved until every sampled pose clears every
    circle, and ``body`` if given, by ``clearance`` (up to ``config.clear_tolerance``); the
    ends stay pinned. Unchanged when it already does. ``clearance`` is one number or one per
    link and obstacle (the circles, then the body), shape (n, C) or (n, C + 1): the planner
    raises it where a finished candidate came too close.

    Each Gauss-Newton step constrains only the deepest sample of each violated stretch (the
    local minima of each link's gap to each circle: neighbouring samples give near-parallel
    rows whose least-change solution is a large, wiggly move) and takes the change of least
    bending (second differences of the coefficients), so the path bends smoothly around the
    circle instead of growing a bump that the retiming must slow down for."""
    circles = np.asarray(circles, float).reshape(-1, 3)
    if not (len(circles) or body is not None) or config.clear_iterations == 0:
        return path
    basis = _basis_at(tuple(path.t), config.clear_samples)
    ctrl = np.array(path.c, float)
    C = len(circles)
    clearance = np.broadcast_to(np.asarray(clearance, float), (arm.n, C + (body is not None)))
    low = clearance - config.clear_tolerance
    q = basis @ ctrl
    # the circles' gaps at every sample in one compiled call; the body's exactly only where
    # they may be short of the clearance (elsewhere a bound above it is all the clearing
    # needs: its exact root search is the costly part)
    clear = True
    if C:
        gaps = _circle_kernel(arm, C, len(basis))(q.T, circles.T)[0]  # n C x S
        clear = bool(np.all(gaps.T.reshape(-1, arm.n, C) >= low[:, :C]))
    body_gap = None if body is None else body_gaps_below(arm, q, body, clearance[:, -1])
    if clear and (body_gap is None or np.all(body_gap >= low[:, -1])):
        return path  # most paths: clear already, no gradient needed
    step = _clearing_step(arm, C, body is not None, tuple(path.t), config)
    levels = (
        clearance.ravel() if body is None else np.append(clearance[:, :C].ravel(), clearance[:, -1])
    )
    for _ in range(config.clear_iterations):
        rows = () if body is None else _body_rows(arm, q, body, body_gap, clearance[:, -1])
        moved, active = step(ctrl, circles.T, levels, *rows)
        if not active:
            break
        ctrl = moved
        if body is not None:
            q = basis @ ctrl
            body_gap = body_gaps_below(arm, q, body, clearance[:, -1])
    return BSpline(path.t, ctrl, 3)


def _body_rows(
    arm: Arm, q: np.ndarray, body: Body, gaps: np.ndarray, level: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The body's rows of a clearing step at the samples q (S, n): each link's gap (n x S)
    and, where it is the deepest of a stretch short of ``level`` (the only rows the step
    uses), its gradient in q (n n x S, each sample's (link, joint) matrix column-major; zero
    elsewhere: the exact gradient is a root search per link)."""
    short = level - gaps  # (S, n)
    deepest = short > 0
    deepest[1:] &= short[1:] >= short[:-1]
    deepest[:-1] &= short[:-1] >= short[1:]
    rows = np.flatnonzero(deepest.any(axis=1))
    grad = np.zeros((len(q), arm.n, arm.n))
    if len(rows):
        grad[rows] = body_gaps_with_gradient(arm, q[rows], body)[1]
    return gaps.T, grad.transpose(0, 2, 1).reshape(len(q), -1).T


def obstacle_gaps(
    arm: Arm,
    q: np.ndarray,
    circles: np.ndarray,
    body: Body | None,
    below: float | np.ndarray | None = None,
) -> np.ndarray:
    """Every link's gap to every circle and then to the body if given: (S, n, C [+ 1]).
    With ``below`` (one level, or one per link) the body's gaps are exact only where they
    may be below it, and elsewhere lower bounds at or above it (`body_gaps_below`)."""
    gaps = circle_gaps(arm, q, circles) if len(circles) else np.zeros(q.shape + (0,))
    if body is None:
        return gaps
    body_gap = body_gaps(arm, q, body) if below is None else body_gaps_below(arm, q, body, below)
    return np.concatenate([gaps, body_gap[..., None]], axis=-1)


def link_circle_gaps(joints: ca.SX, centres: ca.SX) -> list[ca.SX]:
    """Symbolic `geometry.circle_gaps` of one pose: each link's distance to each circle minus
    its radius, link-major, from the joint positions (2 x n + 1) and the circles (3 x C)."""
    gaps = []
    for i in range(joints.shape[1] - 1):
        a, b = joints[:, i], joints[:, i + 1]
        link = b - a
        for k in range(centres.shape[1]):
            c = centres[:2, k]
            along = ca.dot(c - a, link) / ca.fmax(ca.dot(link, link), 1e-300)
            offset = a + ca.fmin(ca.fmax(along, 0), 1) * link - c
            gaps.append(ca.sqrt(ca.fmax(ca.dot(offset, offset), 1e-24)) - centres[2, k])
    return gaps


@lru_cache(maxsize=64)
def _circle_kernel(arm: Arm, circles: int, samples: int) -> BufferedFunction:
    """``(q (n x S), circles (3 x C)) -> (gaps (n C x S), d gaps / d q (n n C x S))``: each
    link's distance to each circle minus its radius (`geometry.circle_gaps`, link-major) and
    its gradient, at S poses, compiled."""
    n = arm.n
    q, centres = ca.SX.sym("q", n), ca.SX.sym("circles", 3, circles)
    gap = ca.vertcat(*link_circle_gaps(arm.model.joint_positions(q), centres))
    jacobian = ca.densify(ca.vec(ca.jacobian(gap, q)))
    one = ca.Function("circle_gaps", [q, centres], [ca.densify(gap), jacobian])
    Q, C = ca.MX.sym("q", n, samples), ca.MX.sym("circles", 3, circles)
    outputs = one.map(samples)(Q, ca.repmat(C, 1, samples))
    return BufferedFunction(compiled(ca.Function(f"circle_gaps_{samples}", [Q, C], outputs)))


@lru_cache(maxsize=64)
def _clearing_step(
    arm: Arm, circles: int, body: bool, knots: tuple[float, ...], config: PathConfig
) -> BufferedFunction:
    """One Gauss-Newton step of `clear_path`, compiled: ``(ctrl (m x n), circles (3 x C),
    clearance (n C link-major, then n for the body), [body gaps (n x S), their gradients
    (n n x S): `_body_rows`]) -> (ctrl after the step, whether any gap was short of the
    clearance by more than the tolerance)``; the step is taken only where one was (the loop
    stops where it was not). The body's gaps come from outside: a root search per link.

    The step in its primal form: with G the rows of the deepest samples, W the inverse of
    the bending metric and d the damping,
    W G^T (G W G^T + d I)^-1 need = (G^T G + d W^-1)^-1 G^T need. G^T G and G^T need are
    sums over the samples of each sample's rows (its basis row, four coefficients wide,
    times its gaps' gradients), so one function per sample is mapped over them and a
    constant sparse scatter adds them up; the system is banded (cubic B-splines, second
    differences) and solved by a banded Cholesky. The damping, 1e-6 times the mean of
    diag(G W G^T), uses that a row's entry there is its sample's basis row's W-norm times
    its gap gradient's squared norm. (It replaced numpy's loop over the dual form, whose
    last digits differ: on paths the clearing cannot take out of a circle, dropped after it,
    the iterates drift apart.)"""
    n, C, S = arm.n, circles, config.clear_samples
    R = n * C + (n if body else 0)  # rows per sample
    m = len(knots) - 4
    F, M = m - 4, m * n
    basis = _basis_at(knots, S)
    first = np.minimum([int(np.flatnonzero(row)[0]) for row in basis], m - 4)
    window = np.stack([basis[i, f : f + 4] for i, f in enumerate(first)])  # S x 4
    bending = np.diff(np.eye(m), 2, axis=0)[:, 2 : m - 2]
    metric = bending.T @ bending + config.clear_stiffness * np.eye(F)
    B0 = basis[:, 2 : m - 2]
    leverage = np.einsum("if,fg,ig->i", B0, np.linalg.inv(metric), B0)

    # one sample: its shortfalls, and its rows' sums where it is the deepest of a stretch
    q, centres, clear = ca.SX.sym("q", n), ca.SX.sym("circles", 3, C), ca.SX.sym("clear", R)
    before, after, b = ca.SX.sym("before", R), ca.SX.sym("after", R), ca.SX.sym("b", 4)
    body_gap, body_jac = ca.SX.sym("body_gap", n if body else 0), ca.SX.sym("body_jac", n, n)
    circle_gap = ca.vertcat(ca.SX(0, 1), *link_circle_gaps(arm.model.joint_positions(q), centres))
    gap = ca.vertcat(circle_gap, body_gap)
    jac = ca.vertcat(ca.jacobian(circle_gap, q), body_jac if body else ca.SX(0, n))
    short = clear - gap
    deepest = (short > 0) * (short >= before) * (short >= after)
    rows = jac * ca.repmat(deepest, 1, n)
    # (a link with no point over the body's x range has an infinite gap: not a row)
    outer, push = ca.mtimes(rows.T, jac), ca.mtimes(rows.T, ca.if_else(deepest, short, 0))
    given = [body_gap] + ([ca.vec(body_jac)] if body else [])
    shortfall = ca.Function("shortfall", [q, centres, clear, body_gap], [short])
    sums = ca.Function(
        "sample_sums",
        [q, centres, clear, before, after, b, *given],
        [
            ca.vec(ca.kron(ca.mtimes(b, b.T), outer)),
            ca.kron(b, push),
            ca.sum1(ca.sum2(rows * jac)),
            ca.sum1(deepest),
        ],
    )
    # the scatter of sample i's (4n x 4n) block and 4n push into the full (m n) system
    a_rows, a_cols, p_rows, p_cols = [], [], [], []
    for i, f in enumerate(first):
        for u in range(4 * n):
            row = f * n + u
            p_rows.append(row)
            p_cols.append(4 * n * i + u)
            for v in range(4 * n):
                a_rows.append((f * n + v) * M + row)  # column-major vec of the full system
                a_cols.append(16 * n * n * i + 4 * n * v + u)
    scatter = ca.DM(ca.Sparsity.triplet(M * M, 16 * n * n * S, a_rows, a_cols), 1.0)
    gather = ca.DM(ca.Sparsity.triplet(M, 4 * n * S, p_rows, p_cols), 1.0)

    ctrl = ca.MX.sym("ctrl", m, n)
    circ, level = ca.MX.sym("circles", 3, C), ca.MX.sym("clearance", R)
    gaps = ca.MX.sym("body_gaps", n if body else 0, S)
    grads = [ca.MX.sym("body_gradients", n * n, S)] if body else []
    qs = ca.mtimes(ca.DM(basis), ctrl).T  # n x S
    every = [qs, ca.repmat(circ, 1, S), ca.repmat(level, 1, S)]
    shorts = shortfall.map(S)(*every, gaps)  # R x S
    edge = ca.DM.ones(R, 1) * -np.inf
    before_, after_ = ca.horzcat(edge, shorts[:, :-1]), ca.horzcat(shorts[:, 1:], edge)
    blocks, pushes, norms, count = sums.map(S)(
        *every, before_, after_, ca.DM(window.T), gaps, *grads
    )
    free = slice(2 * n, (m - 2) * n)
    system = ca.reshape(ca.mtimes(scatter, ca.vec(blocks)), M, M)[free, free]
    rhs = ca.mtimes(gather, ca.vec(pushes))[free]
    damping = 1e-6 * ca.mtimes(norms, ca.DM(leverage)) / ca.fmax(ca.sum2(count), 1) + 1e-12
    system = system + damping * ca.DM(np.kron(metric, np.eye(n)))
    step = _banded_solve(F * n, 4 * n - 1)(system, rhs)
    step = step * ca.fmin(1, config.clear_step / ca.fmax(ca.mmax(ca.fabs(step)), 1e-12))
    active = ca.mmax(shorts) > config.clear_tolerance
    step = ca.if_else(active, step, ca.MX.zeros(F * n))
    moved = ctrl + ca.vertcat(ca.MX.zeros(2, n), ca.reshape(step, n, F).T, ca.MX.zeros(2, n))
    name = f"clearing_step_{n}_{C}_{int(body)}_{S}_{m}"
    inputs = [ctrl, circ, level] + ([gaps, *grads] if body else [])
    return BufferedFunction(compiled(ca.Function(name, inputs, [moved, active])))


def _banded_solve(size: int, band: int) -> ca.Function:
    """``(K (size x size), b) -> K^-1 b`` for a symmetric positive definite K whose entries
    beyond ``band`` off the diagonal are zero: a Cholesky factorisation within the band."""
    K, b = ca.SX.sym("K", size, size), ca.SX.sym("b", size)
    L: dict[tuple[int, int], ca.SX] = {}
    for i in range(size):
        for j in range(max(0, i - band), i + 1):
            s = K[i, j] - sum((L[i, k] * L[j, k] for k in range(max(0, i - band), j)), ca.SX(0))
            L[i, j] = ca.sqrt(s) if i == j else s / L[j, j]
    y: list[ca.SX] = []
    for i in range(size):
        below = sum((L[i, k] * y[k] for k in range(max(0, i - band), i)), ca.SX(0))
        y.append((b[i] - below) / L[i, i])
    x: list[ca.SX] = [ca.SX(0)] * size
    for i in reversed(range(size)):
        above = sum((L[k, i] * x[k] for k in range(i + 1, min(size, i + band + 1))), ca.SX(0))
        x[i] = (y[i] - above) / L[i, i]
    return ca.Function("banded_solve", [K, b], [ca.vertcat(*x)])


@lru_cache(maxsize=16)
def _basis_at(knots: tuple[float, ...], samples: int) -> np.ndarray:
    """The cubic B-spline basis of ``knots`` at ``samples`` equally spaced s in [0, 1]."""
    m = len(knots) - 4
    basis = BSpline(np.asarray(knots), np.eye(m), 3)(np.linspace(0.0, 1.0, samples))
    basis.flags.writeable = False
    return basis


class ArcPath:
    """A path q(s), s in [0, 1], reparametrised by its joint-space arc length sigma.

    A predicted path starts and ends at rest, so q'(s) vanishes there and sdot^2 would be
    unbounded; by arc length |dq/dsigma| = 1 everywhere and both rests are sdot = 0.
    """

    def __init__(self, path: BSpline, samples: int = 400):
        self.path = path
        self._s = np.linspace(0.0, 1.0, samples + 1)
        speed = np.linalg.norm(path(self._s, 1), axis=1)
        self._sigma = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))]) / samples
        self.length = float(self._sigma[-1])
        self._eps = 0.5 / samples  # the direction at a rest: taken just inside the path

    def derivatives(self, sigma: np.ndarray):
        """q, dq/dsigma and d2q/dsigma2 at the given arc lengths."""
        s = np.interp(sigma, self._sigma, self._s)
        q = self.path(s)
        s_in = np.clip(s, self._eps, 1.0 - self._eps)
        d1, d2 = self.path(s_in, 1), self.path(s_in, 2)
        norm2 = np.maximum(np.sum(d1 * d1, axis=1, keepdims=True), 1e-18)
        unit = d1 / np.sqrt(norm2)
        curvature = (d2 - np.sum(unit * d2, axis=1, keepdims=True) * unit) / norm2
        return q, unit, curvature
