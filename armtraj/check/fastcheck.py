"""A fast feasibility check for the planner's millisecond budget, stricter than `verify`.

The same physics and constraints as the reference verifier, with every margin derived from
the problem and the trajectory at hand (DESIGN.md: never from one preset's numbers):

- *States.* One compiled CasADi call integrates the dynamics with fixed-step RK4, ``S``
  steps per interval (about ``grid_points`` over the whole trajectory, so a coarse grid is
  stepped as finely as a fine one), and beside it a second run with one step for every
  ``coarse_ratio`` of those. Their largest difference at the shared nodes, ``e`` per state
  component, bounds the fine run's error (RK4's global error goes as h^4: the fine run's is
  about ratio^4 - 1 times smaller than the difference); the reference's own integration
  tolerance, accumulated over the intervals, is added to it. Every RK4 node is a check
  point, and the dynamics there (under the interval's own torque, so from both sides at a
  knot) are exact.
- *Between check points* (a span of length ``h = dt / S`` inside one interval, where the
  motion is smooth), each constraint is bounded the way the reference proves it, with the
  derivatives it bounds by interval arithmetic estimated from the span's ends instead:
  a function with values a, b at the ends and ``|g''| <= M`` stays within the chord plus
  ``M tau (h - tau) / 2``. ``M`` is the larger end value of ``|g''|`` plus its change over
  the span (room for the second derivative's own variation): for joint speeds g'' is the
  jerk (the second derivative, at the span's ends, of the cubic Hermite of qd through the
  exact qdd), for joint limits the exact qdd, for the tool speed the tool's jerk likewise.
  All of it is computed per span inside the compiled call.
- *Geometry.* Every point of link i moves at most ``V_i = sum_{j <= i} L_j max|omega_j|``
  (omega the links' absolute angular speeds, bounded on the span as above) and accelerates
  at most ``A_i = sum_{j <= i} L_j (max|alpha_j| + max omega_j^2)``. A gap that is g0, g1 at
  the span's ends is at least the better of ``(g0 + g1 - rate V_i h) / 2`` (first order)
  and ``min(g0, g1) - M h^2 / 8`` (second order, M bounding the gap's second derivative
  along any one link point). Circles: the exact segment-to-centre distance, rate 1,
  ``M = A_i + V_i^2 / d`` (d a lower bound of the distance to the centre). The body: its
  vertical gap, ``rate = sqrt(1 + S^2)`` and ``M = rate A_i + K V_i^2`` (S, K the profile's
  largest |slope| and |curvature| on its x range), measured over the profile continued by
  its end tangents for ``V_i h`` past the range (a point entering the range comes from
  there, and the continuation keeps the gap's second derivative bounded). Body gaps at the
  check points start as rigorous lower bounds (a link, then each of its pieces: the lower
  end minus `Body.max_height_between` over its x extent) and are measured exactly by
  `body_gaps` wherever the bounds do not already prove the span clear, so a narrow bump of
  any custom body is seen. The state error moves a link point by at most
  ``sum_{j <= i} L_j e_phi_j``, taken off every gap.
- Torque is the input: checked exactly as the reference. Goal: the terminal state plus e.
  Limits (torque, speed, joints, tool) are read from the problem.

`bench/bench_fastcheck.py` measures on thousands of near-miss trajectories (custom bodies,
joint limits, tool speed, 3 links, gravity, coarse grids) that it never passes one the
reference rejects, and what the margins cost in trajectories the reference would pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from armtraj.arm import MOUNT_RADIUS, Arm, joint_positions_np
from armtraj.check.tolerances import GOAL_Q_TOL, GOAL_QD_TOL, SPEED_RTOL, TORQUE_RTOL
from armtraj.check.verifier import VerifyConfig
from armtraj.codegen import BufferedFunction, compiled
from armtraj.geometry import Body, body_gaps, segment_line_gap, segment_point_distance
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


@dataclass(frozen=True)
class FastCheckConfig:
    """How finely the fast check steps the dynamics and cuts links for the body bound."""

    #: RK4 steps (check spans) over the whole trajectory, spread evenly over its intervals.
    grid_points: int = 500
    #: At least this many steps per interval.
    min_steps: int = 10
    #: The comparison run takes one step for this many fine steps (rounding the fine steps
    #: per interval up to a multiple). Their difference bounds the fine run's error, which
    #: is about ratio^4 - 1 times smaller (RK4's global error goes as h^4).
    coarse_ratio: int = 5
    #: Pieces per link in the body's culling bound (more: fewer exact gaps, more bound work).
    body_pieces: int = 4
    #: The reference's integration error, per interval and relative to the state's size,
    #: that the margins leave room for: 10x its rtol + atol.
    reference_error: float = 10 * (VerifyConfig().rtol + VerifyConfig().atol)

    def __post_init__(self) -> None:
        if self.grid_points < 1 or self.min_steps < 1 or self.coarse_ratio < 2:
            raise ValueError("FastCheckConfig: grid_points, min_steps >= 1, coarse_ratio >= 2")
        if self.body_pieces < 1:
            raise ValueError("FastCheckConfig.body_pieces: at least 1")
        if self.reference_error < 0:
            raise ValueError("FastCheckConfig.reference_error: not negative")


@dataclass(frozen=True)
class FastReport:
    """Worst bounds over the whole trajectory, check points and the spans between them."""

    feasible: bool
    reason: str  #: "" when feasible, else the failed checks
    speed_ratio: float  #: bound on max |qd| / limit
    circle_gap: float | None  #: lower bound on the link-to-circle gaps (m)
    body_gap: float | None  #: lower bound on the height over the body profile (m)
    goal_q_error: float  #: bound on max |q(t_f) - goal| (rad)
    goal_qd_error: float  #: bound on max |qd(t_f)| (rad/s)
    tool_speed_ratio: float | None = None  #: bound on the tool speed / limit
    joint_limit_gap: float | None = None  #: lower bound on the distance to a joint limit (rad)
    state_error: float = float("nan")  #: the estimated integration error, largest component
    #: (N,) the speed bound of each interval over the limit, as ``speed_ratio`` of the whole
    #: (the planner slows its path down where an interval is over)
    interval_speed_ratio: np.ndarray | None = None


def _failed(reason: str) -> FastReport:
    nan = float("nan")
    return FastReport(False, reason, nan, None, None, nan, nan)


@dataclass(frozen=True)
class _Motion:
    """The simulated motion on the check grid: N * S spans, nodes 0 .. N * S in order."""

    x: np.ndarray  #: (N*S+1, 2n) states at the nodes
    points: np.ndarray  #: (N*S+1, n+1, 2) joint positions at the nodes (shoulder first)
    qd_bound: np.ndarray  #: (N*S, n) bound on |qd| over each span
    V: np.ndarray  #: (N*S, n) bound on the speed of every point of link i over each span
    A: np.ndarray  #: (N*S, n) bound on the acceleration of every point of link i
    q_top: np.ndarray  #: (N*S, n) upper bound of q over each span
    q_bottom: np.ndarray  #: (N*S, n) lower bound
    tool_bound: np.ndarray | None  #: (N*S,) bound on the tool speed over each span
    h: np.ndarray  #: (N*S,) span lengths
    error: np.ndarray  #: (2n,) bound on the state error of the nodes


class FastChecker:
    """Built once per arm and grid size; ``check`` takes about a millisecond.

    ``arm`` fixes the dynamics; limits (torque, speed, joints) are read from each problem's
    arm, so one checker serves every task of an arm whatever its joint limits.
    """

    def __init__(self, arm: Arm, N: int, cfg: FastCheckConfig | None = None):
        self.arm, self.N = arm, N
        self.cfg = cfg or FastCheckConfig()
        ratio = self.cfg.coarse_ratio
        S = max(self.cfg.min_steps, -(-self.cfg.grid_points // N))
        self.steps = -(-S // ratio) * ratio  #: RK4 steps (check spans) per interval
        self._kernels: dict[bool, BufferedFunction] = {False: self._kernel(tool=False)}

    def _kernel(self, tool: bool) -> BufferedFunction:
        """The compiled simulation with its span bounds (with the tool's, or without)."""
        arm, N, S, ratio = self.arm, self.N, self.steps, self.cfg.coarse_ratio
        n = arm.n
        ode = arm.model.ode
        x, f = ca.SX.sym("x", 2 * n), ca.SX.sym("f", 2 * n)
        tau, h = ca.SX.sym("tau", n), ca.SX.sym("h")
        # A fine step carries f(x) along (first same as last: still four evaluations a step)
        # and bounds everything between its two nodes.
        x1 = arm.model.rk4_step(x, tau, h, k1=f)
        f1 = ode(x1, tau)
        bounds = _span_bounds(arm, x, f, x1, f1, h, tool)
        points = arm.model.joint_positions(x1[:n])[:, 1:]
        fine = ca.Function(
            "fine_step", [ca.vertcat(x, f), tau, h], [ca.vertcat(x1, f1), bounds, ca.vec(points)]
        )
        coarse = ca.Function("coarse_step", [x, tau, h], [arm.model.rk4_step(x, tau, h)])
        # One interval: S steps of dt / S, and S / ratio steps of ratio dt / S from the
        # coarse state (its own trajectory, so the comparison sees the accumulated error).
        z = ca.MX.sym("z", 4 * n)
        tau_m, dt = ca.MX.sym("tau", n), ca.MX.sym("dt")
        xf, xc = z[: 2 * n], z[2 * n :]
        C = S // ratio
        zs, spans, pts = fine.mapaccum(S)(
            ca.vertcat(xf, ode(xf, tau_m)), ca.repmat(tau_m, 1, S), ca.repmat(dt / S, 1, S)
        )
        cs = coarse.mapaccum(C)(xc, ca.repmat(tau_m, 1, C), ca.repmat(dt / C, 1, C))
        end = ca.vertcat(zs[: 2 * n, -1], cs[:, -1])
        interval = ca.Function(
            "check_interval", [z, tau_m, dt], [end, zs[: 2 * n, :], spans, pts, cs]
        )
        Z0, TAU, DT = ca.MX.sym("Z0", 4 * n), ca.MX.sym("TAU", n, N), ca.MX.sym("DT", N)
        _, xs, spans, pts, cs = interval.mapaccum(N)(Z0, TAU, DT.T)
        name = "fast_check_tool" if tool else "fast_check"
        return BufferedFunction(compiled(ca.Function(name, [Z0, TAU, DT], [xs, spans, pts, cs])))

    # -- the motion ---------------------------------------------------------------------
    def _motion(self, problem: Problem, traj: Trajectory) -> _Motion:
        n, N, S, ratio = self.arm.n, self.N, self.steps, self.cfg.coarse_ratio
        tool = problem.tool_speed_limit is not None
        if tool not in self._kernels:
            self._kernels[tool] = self._kernel(tool)
        x0 = np.concatenate([np.asarray(problem.start, float), np.zeros(n)])
        dt = np.diff(traj.t)
        xs, spans, pts, cs = self._kernels[tool](np.concatenate([x0, x0]), traj.tau.T, dt)
        x = np.concatenate([x0[None], xs.T])
        points = np.concatenate(
            [joint_positions_np(self.arm, x0[:n])[None], _with_origin(pts.T.reshape(-1, n, 2))]
        )
        fine = xs.T.reshape(N, S, 2 * n)[:, ratio - 1 :: ratio]
        diff = np.abs(fine - cs.T.reshape(fine.shape)).max(axis=(0, 1))
        scale = np.abs(x).max(axis=0) + 1.0
        error = diff + self.cfg.reference_error * N * scale
        b = spans.T
        return _Motion(
            x=x,
            points=points,
            qd_bound=b[:, :n],
            V=b[:, n : 2 * n],
            A=b[:, 2 * n : 3 * n],
            q_top=b[:, 3 * n : 4 * n],
            q_bottom=b[:, 4 * n : 5 * n],
            tool_bound=b[:, 5 * n] if tool else None,
            h=np.repeat(dt / S, S),
            error=error,
        )

    def dense_states(self, problem: Problem, traj: Trajectory) -> np.ndarray:
        """States at the check points: (N * S + 1, 2n), knots once."""
        return self._motion(problem, traj).x

    # -- the check ----------------------------------------------------------------------
    def check(self, problem: Problem, traj: Trajectory) -> FastReport:
        """Check one trajectory for ``problem``, with that problem's own limits, circles and
        body."""
        arm, n = problem.arm, self.arm.n
        if _dynamics(arm) != _dynamics(self.arm):
            return _failed("not the checker's arm")
        dt = np.diff(traj.t)
        if (
            traj.n_intervals != self.N
            or traj.tau.shape[1] != n
            or traj.t[0] != 0
            or not np.all(dt > 0)
            or not np.all(np.isfinite(traj.tau))
        ):
            return _failed("not on the checker's grid")
        m = self._motion(problem, traj)
        if not np.all(np.isfinite(m.x)):
            return _failed("simulation diverged")
        fails = []
        if np.max(np.abs(traj.tau) / np.asarray(arm.torque_limit)) > 1 + TORQUE_RTOL:
            fails.append("torque")
        e_q, e_qd = m.error[:n], m.error[n:]
        e_phi, e_omega = np.cumsum(e_q), np.cumsum(e_qd)
        lengths = np.asarray(arm.lengths)

        span_speed = np.max((m.qd_bound + e_qd) / np.asarray(arm.velocity_limit), axis=1)
        interval_speed = span_speed.reshape(traj.n_intervals, -1).max(axis=1)
        speed = float(interval_speed.max())
        if not speed <= 1 + SPEED_RTOL:
            fails.append("speed")

        tool_ratio = None
        if problem.tool_speed_limit is not None:
            w_max = np.abs(np.cumsum(m.x[:, n:], axis=-1)).max(axis=0)
            e_tool = float(np.sum(lengths * (e_omega + w_max * e_phi)))
            tool_ratio = float((m.tool_bound.max() + e_tool) / problem.tool_speed_limit)
            if not tool_ratio <= 1 + SPEED_RTOL:
                fails.append("tool speed")

        joint_gap = None
        if arm.joint_limits is not None:  # the task's own, not the checker's arm's
            lo, hi = np.asarray(arm.joint_limits, float).T
            low = m.q_bottom.min(axis=0) - e_q - lo
            high = hi - m.q_top.max(axis=0) - e_q
            joint_gap = float(np.min(np.minimum(low, high)))
            if not joint_gap >= 0:
                fails.append("joint limits")

        e_pos = np.cumsum(lengths * e_phi)  # (n,) bound on the position error of link points
        reach = m.V * m.h[:, None]  # (N*S, n): how far link points move over a span
        bend = m.h[:, None] ** 2 / 8  # the chord's error per unit second derivative
        circle_gap = body_gap = None
        if problem.circles:
            c = problem.circles_array
            p = m.points
            g = segment_point_distance(p[:, :-1, None], p[:, 1:, None], c[:, :2]) - c[:, 2]
            first = _span_gap(g[:-1], g[1:], reach[..., None])
            # A point's distance to a centre d has |d''| <= |p''| + |p'|^2 / d.
            with np.errstate(divide="ignore"):
                curv = m.A[..., None] + m.V[..., None] ** 2 / np.maximum(c[:, 2] + first, 0.0)
            second = np.minimum(g[:-1], g[1:]) - curv * bend[..., None]
            lower = np.maximum(first, second) - e_pos[:, None]
            circle_gap = float(lower.min())
            if not circle_gap >= 0:
                fails.append("circle")
        if problem.body is not None:
            body_gap = self._body_gap(problem.body, m, reach, bend, e_pos)
            if not body_gap >= 0:
                fails.append("body")

        gq = float(np.max(np.abs(m.x[-1, :n] - np.asarray(problem.goal)) + e_q))
        gqd = float(np.max(np.abs(m.x[-1, n:]) + e_qd))
        if not (gq <= GOAL_Q_TOL and gqd <= GOAL_QD_TOL):
            fails.append("goal")
        return FastReport(
            not fails,
            ", ".join(fails),
            speed,
            circle_gap,
            body_gap,
            gq,
            gqd,
            tool_speed_ratio=tool_ratio,
            joint_limit_gap=joint_gap,
            state_error=float(m.error.max()),
            interval_speed_ratio=interval_speed,
        )

    def _body_gap(self, body: Body, m: _Motion, reach, bend, e_pos) -> float:
        """Lower bound of every link's height over the body on every span (m), from lower
        bounds of the gaps at the nodes, tightened (whole links, then pieces, then exact)
        only where a span is not yet proved clear."""
        arm, n = self.arm, self.arm.n
        prof = _profile(body)
        p = m.points
        a = p[:, :-1].copy()
        b = p[:, 1:]
        a[:, 0] = (b[:, 0] - a[:, 0]) / arm.lengths[0] * MOUNT_RADIUS
        margin = reach.max(axis=0)  # (n,): the tangent continuation past the x range
        rate = prof.rate
        # The vertical gap of a link point has |g'| <= rate |p'| and, over the profile
        # continued by its end tangents (C^1), |g''| <= rate |p''| + K |p'|^2.
        need = rate * reach
        curv = (rate * m.A + prof.curvature * m.V**2) * bend
        slack = rate * e_pos
        g = _body_lower_bound(prof, a, b, margin, 1)  # (N*S+1, n)
        tiers = (
            lambda i: _body_lower_bound(prof, a[i], b[i], margin, self.cfg.body_pieces),
            lambda i: np.minimum(
                body_gaps(arm, m.x[i, :n], body), _edge_gaps(prof, a[i], b[i], margin)
            ),
        )
        for tier in (*tiers, None):
            g0, g1 = g[:-1], g[1:]
            first = _span_gap(g0, g1, need)
            lower = np.maximum(first, np.minimum(g0, g1) - curv) - slack
            open_ = (lower < 0).any(axis=-1)
            if tier is None or not open_.any():
                break
            nodes = np.zeros(len(g), bool)
            nodes[:-1] |= open_
            nodes[1:] |= open_
            i = np.flatnonzero(nodes)
            g[i] = np.maximum(g[i], tier(i))
        return float(lower.min())


def _with_origin(p: np.ndarray) -> np.ndarray:
    return np.concatenate([np.zeros(p.shape[:-2] + (1, 2)), p], axis=-2)


def _span_bounds(arm: Arm, xa, fa, xb, fb, h, tool: bool) -> ca.SX:
    """Bounds over one span from the states and derivatives at its ends (CasADi SX):
    |qd| (n), speeds V and accelerations A of link points (n each), top and bottom of q
    (n each), with ``tool`` the tool speed (1)."""
    n = arm.n
    qa, qb, qda, qdb = xa[:n], xb[:n], xa[n:], xb[n:]
    qdda, qddb = fa[n:], fb[n:]
    jerk = _curvature(qda, qdb, qdda, qddb, h)
    qd_bound = _abs_chord_max(qda, qdb, jerk, h)
    cum = lambda v: ca.vertcat(*[ca.sum1(v[: i + 1]) for i in range(n)])  # noqa: E731
    wa, wb = cum(qda), cum(qdb)
    w_jerk = _curvature(wa, wb, cum(qdda), cum(qddb), h)
    omega = _abs_chord_max(wa, wb, w_jerk, h)
    lengths = ca.DM(arm.lengths)
    V = cum(lengths * omega)
    alpha_a, alpha_b = cum(qdda), cum(qddb)
    alpha = ca.fmax(ca.fabs(alpha_a), ca.fabs(alpha_b)) + ca.fabs(alpha_b - alpha_a)
    A = cum(lengths * (alpha + omega**2))
    acc = ca.fmax(ca.fabs(qdda), ca.fabs(qddb)) + ca.fabs(qddb - qdda)
    top = _chord_max(qa, qb, acc, h)
    bottom = -_chord_max(-qa, -qb, acc, h)
    if not tool:
        return ca.vertcat(qd_bound, V, A, top, bottom)
    # The tool: velocity and acceleration at both ends, the jerk of their cubic Hermite.
    model = arm.model
    q, qd, qdd = (ca.SX.sym(name, n) for name in ("q", "qd", "qdd"))
    v = model.tool_velocity(q, qd)
    tool = ca.Function("tool", [q, qd, qdd], [v, ca.jtimes(v, q, qd) + ca.jtimes(v, qd, qdd)])
    va, aa = tool(qa, qda, qdda)
    vb, ab = tool(qb, qdb, qddb)
    delta = (vb - va) / h
    d0 = (6 * delta - 4 * aa - 2 * ab) / h
    d1 = (-6 * delta + 2 * aa + 4 * ab) / h
    tool_jerk = ca.fmax(ca.norm_2(d0), ca.norm_2(d1)) + ca.norm_2(d1 - d0)
    tool_bound = ca.fmax(ca.norm_2(va), ca.norm_2(vb)) + tool_jerk * h**2 / 8
    return ca.vertcat(qd_bound, V, A, top, bottom, tool_bound)


def _dynamics(arm: Arm) -> tuple:
    return (arm.lengths, arm.com, arm.inertia, arm.mass, arm.gravity)


def _curvature(y0, y1, m0, m1, h):
    """Estimated bound on |y''| over a span from the cubic Hermite through the end values
    y0, y1 and slopes m0, m1: the larger end value plus its change over the span."""
    delta = (y1 - y0) / h
    d0 = (6 * delta - 4 * m0 - 2 * m1) / h
    d1 = (-6 * delta + 2 * m0 + 4 * m1) / h
    return ca.fmax(ca.fabs(d0), ca.fabs(d1)) + ca.fabs(d1 - d0)


def _chord_max(a, b, m, h):
    """Upper bound on [0, h] of a function with values a, b at the ends and |g''| <= m:
    the max of the chord plus m tau (h - tau) / 2 (the linear interpolation error bound)."""
    slope = (b - a) / h
    c = 0.5 * m
    tau = ca.fmin(ca.fmax(0.5 * h + slope / ca.fmax(2 * c, 1e-300), 0.0), h)
    return ca.fmax(ca.fmax(a, b), a + slope * tau + c * tau * (h - tau))


def _abs_chord_max(a, b, m, h):
    return ca.fmax(_chord_max(a, b, m, h), _chord_max(-a, -b, m, h))


def _span_gap(g0, g1, need) -> np.ndarray:
    """Lower bound of a gap over a span from its end values, when it changes at most
    ``need / h`` per second: (g0 + g1 - need) / 2, never above either end."""
    return np.minimum(0.5 * (g0 + g1 - need), np.minimum(g0, g1))


@dataclass(frozen=True)
class _Profile:
    """What the body check needs of a profile, computed once per body."""

    body: Body
    rate: float  #: sqrt(1 + S^2), S the largest |slope| on the x range
    curvature: float  #: the largest |y''| on the x range
    ends: tuple[tuple[float, float, float], ...]  #: (x, height, slope) at lo and hi


@lru_cache(maxsize=64)
def _profile(body: Body) -> _Profile:
    poly = np.asarray(body.poly, float)
    second = np.polyder(poly, 2) if len(poly) > 2 else np.zeros(1)
    lo, hi = body.x_range
    x = [lo, hi] + [
        r.real for r in np.roots(np.polyder(second)) if len(second) > 1 and lo <= r.real <= hi
    ]
    curvature = float(np.max(np.abs(np.polyval(second, np.asarray(x)))))
    slope = np.polyder(poly) if len(poly) > 1 else np.zeros(1)
    ends = tuple((e, float(np.polyval(poly, e)), float(np.polyval(slope, e))) for e in (lo, hi))
    return _Profile(body, float(np.hypot(1.0, body.max_abs_slope())), curvature, ends)


def _body_lower_bound(prof: _Profile, a, b, margin, pieces: int) -> np.ndarray:
    """A rigorous lower bound of each segment's height over the profile continued by its
    end tangents for ``margin`` past its x range: over ``pieces`` pieces, the lower end of
    a piece minus the profile's maximum under it (`Body.max_height_between`, which counts
    the end values for x beyond the range, plus the tangents' rise there); +inf for a
    segment with no point over the extended range."""
    body = prof.body
    lo, hi = body.x_range
    if pieces == 1:  # the whole links (the check's first tier): no pieces to cut
        x, y = np.stack([a[..., 0], b[..., 0]], -1), np.stack([a[..., 1], b[..., 1]], -1)
    else:
        s = np.linspace(0.0, 1.0, pieces + 1)[:, None]
        pts = a[..., None, :] + s * (b - a)[..., None, :]  # (..., n, K+1, 2)
        x, y = pts[..., 0], pts[..., 1]
    x0, x1 = np.minimum(x[..., :-1], x[..., 1:]), np.maximum(x[..., :-1], x[..., 1:])
    y0 = np.minimum(y[..., :-1], y[..., 1:])
    m = margin[:, None]
    (_, _, slope_lo), (_, _, slope_hi) = prof.ends
    top = body.max_height_between(x0, x1)
    if slope_lo < 0:  # the tangents' rise beyond the ends, where they rise
        top = top - slope_lo * np.clip(lo - x0, 0.0, m)
    if slope_hi > 0:
        top = top + slope_hi * np.clip(x1 - hi, 0.0, m)
    relevant = (x1 >= lo - m) & (x0 <= hi + m)
    return np.where(relevant, y0 - top, np.inf).min(axis=-1)


def _edge_gaps(prof: _Profile, a, b, margin) -> np.ndarray:
    """Min of the height over the end tangents of each segment's points with x within
    ``margin`` (per link) beyond either end of the x range; +inf where it has none."""
    (lo, y_lo, s_lo), (hi, y_hi, s_hi) = prof.ends
    return np.minimum(
        segment_line_gap(a, b, lo - margin, np.full_like(margin, lo), (lo, y_lo, s_lo)),
        segment_line_gap(a, b, np.full_like(margin, hi), hi + margin, (hi, y_hi, s_hi)),
    )
