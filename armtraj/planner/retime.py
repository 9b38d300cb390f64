"""Time-optimal retiming of a fixed path (TOPP by reachability analysis).

Along a path q(s) the arm's state is (s, x = sdot^2) and the dynamics are linear in
(u = sddot, x):

    tau = H(q) q' u + (H(q) q'' + C(q, q')) x + G(q),   |qd_j| = |q'_j| sqrt(x),

so torque, joint-speed and tool-speed limits are linear constraints on (u, x) at each grid
point: the minimum-time timing of the path is a sequence of two-variable LPs (Pham & Pham,
"A new approach to time-optimal path parameterization based on reachability analysis",
IEEE T-RO 2018). A backward pass computes the largest x from which the rest of the path can
still be traversed and stopped at the goal; a forward pass then takes the largest
acceleration that stays in those sets. u is eliminated from each LP in closed form
(Fourier-Motzkin), so a pass is a short loop over scalars: both passes are one CasADi
function (``mapaccum`` over the grid), compiled to C like the planner's other kernels.

The planner uses it on the network's predicted path: the prediction's geometry is kept and
its timing replaced by the fastest one the limits allow. The optimal trajectory is the fastest
timing of its own path, so the remaining gap comes from the path's error alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, reduce

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline

from armtraj.arm import Arm
from armtraj.codegen import BufferedFunction, compiled
from armtraj.planner.path import ArcPath
from armtraj.trajectory import Guess


@dataclass(frozen=True)
class RetimeConfig:
    """Discretisation and margins of the retiming."""

    grid: int = 100  #: path grid intervals
    torque_margin: float = 0.005  #: fraction of the torque limits kept in reserve
    speed_margin: float = 0.001  #: fraction of the speed limits kept in reserve

    def __post_init__(self) -> None:
        if self.grid < 2:
            raise ValueError("RetimeConfig.grid: at least 2 intervals")
        if not (0 <= self.torque_margin < 0.5 and 0 <= self.speed_margin < 0.5):
            raise ValueError("RetimeConfig: margins must be in [0, 0.5)")


def speed_bound(problem, intervals: int) -> float:
    """The t_f below which no trajectory of the task on ``intervals`` uniform intervals of
    constant torque comes: each joint travels ``|goal - start|`` no faster than its speed
    limit, from rest to rest, and on such a grid its speed grows about linearly over the
    first interval and falls over the last, half an interval at full speed lost in each.

    Not a proof (a joint's speed may grow faster than linearly within an interval), but the
    exact optima meet it from above: of the 4-start optima of hera-reach seed 0 (170 solved)
    and seed 3 (92), none is below it, 106 and 57 are within 0.03% (the OCP's own speed
    back-off: these tasks are limited by speed alone)."""
    travel = np.abs(np.subtract(problem.goal, problem.start)) / np.asarray(
        problem.arm.velocity_limit
    )
    return float(travel.max()) * intervals / (intervals - 1)


class Retimer:
    """Retiming for one arm; its path-dynamics function is built once and reused."""

    def __init__(self, arm: Arm, config: RetimeConfig | None = None):
        self.config = config or RetimeConfig()
        self.arm = arm
        n = arm.n
        terms = path_terms_function(arm)
        self._terms = BufferedFunction(compiled(terms.map(self.config.grid + 1)))
        self._profile = BufferedFunction(
            compiled(reachable_profile_function(n, self.config.grid + 1))
        )
        self._last: tuple[BSpline, tuple | None] | None = None  # see `_geometry`

    def retime(
        self,
        problem,
        path: BSpline,
        N: int,
        speed_scale: np.ndarray | None = None,
        torque_scale: np.ndarray | None = None,
    ) -> Guess | None:
        """The fastest timing of ``path`` (a spline on s in [0, 1]) within the limits, sampled
        on N equal time intervals. None when no timing keeps the torques within their limits.

        ``speed_scale``, ``torque_scale`` (grid + 1 factors in (0, 1], at the grid's points,
        which are equally spaced in arc length): the speed limits (the joints' and the tool's)
        and the torque limits scaled there, to slow the path down where a projection of its
        timing came out over them (`grid_positions`).
        """
        timing = self.timing(problem, path, speed_scale, torque_scale)
        return None if timing is None else timing.sample(N)

    def speed_bound_guess(
        self,
        problem,
        intervals: int,
        substeps: int,
        speed: float,
        scale: np.ndarray | None = None,
    ) -> Guess | None:
        """The straight joint-space line timed at the speed bound, on ``intervals`` uniform
        intervals of ``substeps`` Radau nodes: the arm gathers its speed over the first
        interval at constant acceleration, cruises with the slowest joint at ``speed`` times
        its limit, and sheds it over the last interval, as the exact optimum of a task
        limited by speed alone does; t_f is then `speed_bound` / ``speed``. ``scale``: each
        knot's speed as a fraction of the cruise (intervals + 1 of them; the speed is linear
        in time between knots), lowered where the dynamics over the end intervals make a
        projection overshoot; t_f grows by the distance that loses. Torques are each
        interval's mean of the path dynamics. None where that timing needs more than the
        torque limits (less the torque margin) or the tool-speed limit times ``speed``: the
        task is not limited by the joints' speed alone, or where start and goal are the same
        pose (no travel to time)."""
        arm, N, G = self.arm, intervals, self.config.grid
        travel = np.subtract(problem.goal, problem.start)
        if not np.any(travel):
            return None
        # ds/dt at each knot (s in [0, 1] along the line), linear in time within an interval
        rate = speed / float(np.max(np.abs(travel) / np.asarray(arm.velocity_limit)))
        knot_rate = np.full(N + 1, rate) if scale is None else rate * np.asarray(scale, float)
        knot_rate[[0, -1]] = 0.0
        covered = (knot_rate[:-1] + knot_rate[1:]) / 2  # of the line per unit time
        h = 1.0 / float(np.sum(covered))  # N intervals of h cover the line
        s_knot = np.concatenate([[0.0], np.cumsum(h * covered)])

        def state(t: np.ndarray):
            """s, ds/dt and d2s/dt2 at times t."""
            k = np.clip((t / h).astype(int), 0, N - 1)
            accel = (knot_rate[k + 1] - knot_rate[k]) / h
            local = t - k * h
            s = s_knot[k] + knot_rate[k] * local + 0.5 * accel * local**2
            return np.clip(s, 0.0, 1.0), knot_rate[k] + accel * local, accel

        # the path dynamics along the line (q' = travel, q'' = 0) on the retiming's grid
        s_grid = np.linspace(0.0, 1.0, G + 1)
        q_grid = problem.start + s_grid[:, None] * travel
        dq = np.repeat(travel[None, :], G + 1, axis=0)
        a, b, c, tool2 = (m.T for m in self._terms(q_grid.T, dq.T, np.zeros_like(dq).T))
        limit = problem.tool_speed_limit
        if limit is not None and float(np.max(tool2)) * rate**2 > (speed * limit) ** 2:
            return None
        # each interval's torque: the mean of the path dynamics at four points in it, each
        # term interpolated linearly on the uniform grid (all of them at once)
        t_mid = ((np.arange(N)[:, None] + (np.arange(4) + 0.5) / 4) * h).ravel()
        s_m, sd_m, sdd_m = state(t_mid)
        at = s_m * G
        k = np.minimum(at.astype(int), G - 1)
        w = (at - k)[:, None]
        abc = np.concatenate([a, b, c], axis=1)  # (G + 1, 3n)
        terms = (abc[k] * (1 - w) + abc[k + 1] * w).T
        n = arm.n
        tau = terms[:n] * sdd_m + terms[n : 2 * n] * sd_m**2 + terms[2 * n :]
        tau = tau.T.reshape(N, 4, n).mean(axis=1)
        if np.any(np.abs(tau) > (1 - self.config.torque_margin) * np.asarray(arm.torque_limit)):
            return None
        fractions = _radau_fractions(substeps)
        t_nodes = np.concatenate([[0.0], ((np.arange(N)[:, None] + fractions) * h).ravel()])
        s, sd, _ = state(t_nodes)
        nodes = np.concatenate([problem.start + s[:, None] * travel, sd[:, None] * travel], axis=1)
        nodes[-1, :n], nodes[-1, n:] = problem.goal, 0.0
        knots = nodes[::substeps]
        return Guess(N * h, knots[:, :n], knots[:, n:], tau, nodes=nodes)

    def timing(
        self,
        problem,
        path: BSpline,
        speed_scale: np.ndarray | None = None,
        torque_scale: np.ndarray | None = None,
    ) -> Timing | None:
        """The fastest timing of ``path`` as `retime` finds it, not yet sampled: its t_f is
        known, and the planner samples only the timings it goes on to project."""
        cfg = self.config
        geometry = self._geometry(path)
        if geometry is None:
            return None
        arc, sigma, _, dq, (a, b, c, tool2) = geometry
        if not all(np.all(np.isfinite(m)) for m in (a, b, c, tool2)):
            return None

        arm = self.arm
        tau_hi = np.asarray(arm.torque_limit) * (1 - cfg.torque_margin)
        tau_hi = np.outer(tau_hi, np.ones(cfg.grid + 1) if torque_scale is None else torque_scale)
        vmax = np.asarray(arm.velocity_limit) * (1 - cfg.speed_margin)
        if speed_scale is not None:
            vmax = vmax * np.asarray(speed_scale, float)[:, None]
        with np.errstate(divide="ignore"):
            x_max = np.min((vmax / np.abs(dq)) ** 2, axis=1)
            if problem.tool_speed_limit is not None:
                vtool = problem.tool_speed_limit * (1 - cfg.speed_margin)
                if speed_scale is not None:
                    vtool = vtool * np.asarray(speed_scale, float)
                x_max = np.minimum(x_max, vtool**2 / tool2.ravel())
        x_max[[0, -1]] = 0.0  # rest at both ends
        step = np.diff(sigma)
        x, fail = self._profile(a.T, b.T, c.T, np.minimum(x_max, 1e12), step, tau_hi)
        if fail.item():
            return None
        x = x.ravel()
        speed = np.sqrt(np.maximum(x, 0.0))
        dt = 2 * step / np.maximum(speed[:-1] + speed[1:], 1e-12)
        if not np.all(np.isfinite(dt)) or np.any(dt > 1e3):
            return None
        return Timing(arc, sigma, x, speed, dt, a, b, c)

    def grid_positions(self, path: BSpline, q: np.ndarray) -> np.ndarray:
        """The index of the grid point of `retime` nearest to each pose of ``q`` (poses in
        order along the path, e.g. the knots of a projection of its timing)."""
        geometry = self._geometry(path)
        if geometry is None:  # a path that does not move: every pose is its start
            return np.zeros(len(q), int)
        points = geometry[2]
        nearest = np.argmin(np.linalg.norm(q[:, None, :] - points[None], axis=2), axis=1)
        return np.maximum.accumulate(nearest)  # in order along the path

    def _geometry(self, path: BSpline):
        """The path's arc-length parametrisation, grid, q and dq/dsigma there and the
        path-dynamics terms (points x n each; None for a path that does not move). The
        planner retimes one path several times with other limits (`retime`'s scales): the
        last path's are kept."""
        if self._last is not None and self._last[0] is path:
            return self._last[1]
        arc = ArcPath(path)
        geometry = None
        if arc.length >= 1e-9:
            sigma = np.linspace(0.0, arc.length, self.config.grid + 1)
            q, dq, ddq = arc.derivatives(sigma)
            geometry = (arc, sigma, q, dq, tuple(m.T for m in self._terms(q.T, dq.T, ddq.T)))
        self._last = (path, geometry)
        return geometry


@lru_cache(maxsize=8)
def _radau_fractions(substeps: int) -> np.ndarray:
    """Where an interval's Radau collocation nodes lie, as fractions of it."""
    fractions = np.asarray(ca.collocation_points(substeps, "radau"))
    fractions.flags.writeable = False
    return fractions


def path_terms_function(arm: Arm) -> ca.Function:
    """``(q, q', q'') -> (a, b, c, |tool velocity|^2 per unit sdot^2)`` at one point of a path:
    the path dynamics tau = a sddot + b sdot^2 + c of the module docstring."""
    model = arm.model
    q, dq, ddq = (ca.SX.sym(name, arm.n) for name in ("q", "dq", "ddq"))
    H = model.mass_matrix(q)
    v = model.tool_velocity(q, dq)
    outputs = [H @ dq, H @ ddq + model.coriolis(q, dq), model.gravity(q), ca.dot(v, v)]
    return ca.Function("path_terms", [q, dq, ddq], outputs)


#: |alpha| or a denominator below this counts as zero in the eliminations.
_TINY = 1e-12


#: The passes' step functions with common subexpressions shared: a quarter fewer operations
#: in the compiled passes and in the path optimiser's reverse-mode gradient through them.
_SHARED = {"cse": True}


def _fmin(values):
    return reduce(ca.fmin, values)


def _fmax(values):
    return reduce(ca.fmax, values)


def _safe_div(num, den):
    return num / ca.if_else(ca.fabs(den) > _TINY, den, 1.0)


def _torque_rows(a, b, c, tau_hi, n: int):
    """Each joint's two torque rows alpha u + beta x <= gamma (its upper and lower limit) as
    its upper-u row (alpha = |a_j| > 0) and its lower-u row (alpha = -|a_j|), and whether u
    is in them at all (|a_j| above `_TINY`): a joint's rows bound u on opposite sides, so the
    elimination pairs only an upper row with another joint's lower row (n (n - 1) pairs, not
    all (2n)^2 sign combinations)."""
    upper, lower, moves = [], [], []
    for j in range(n):
        sign = ca.if_else(a[j] > 0, 1.0, -1.0)
        size = ca.fabs(a[j])
        upper.append((size, sign * b[j], tau_hi[j] - sign * c[j]))
        lower.append((-size, -sign * b[j], tau_hi[j] + sign * c[j]))
        moves.append(size > _TINY)
    return upper, lower, moves


def _backward_step(n: int) -> ca.Function:
    """One step of the backward pass at a grid point: the largest controllable x there from
    the next point's bound K, and whether the point's constraints are contradictory.

    Rows alpha u + beta x <= gamma are the torque limits (`_torque_rows`); u is eliminated in
    closed form (Fourier-Motzkin): a joint's rows without u bound x directly, pairs of an
    upper-u and a lower-u row give bounds on x (a joint's own pair cancels: x free), and so
    does each row with the transition x + 2 step u in [0, K] (x_next between 0 and the next
    point's controllable bound)."""
    a, b, c, tau_hi = (ca.SX.sym(name, n) for name in ("a", "b", "c", "tau_hi"))
    K, x_max, step = ca.SX.sym("K"), ca.SX.sym("x_max"), ca.SX.sym("step")
    upper, lower, moves = _torque_rows(a, b, c, tau_hi, n)
    his, los, bads = [ca.fmin(x_max, 1e12)], [ca.SX(0.0)], []
    inf = ca.inf

    def bound(ok, B, G):
        his.append(ca.if_else(ca.logic_and(ok, B > _TINY), _safe_div(G, B), inf))
        los.append(ca.if_else(ca.logic_and(ok, B < -_TINY), _safe_div(G, B), -inf))

    for j in range(n):  # a joint whose torque does not depend on u: its rows bound x
        flat = ca.logic_not(moves[j])
        for beta, gamma in ((b[j], tau_hi[j] - c[j]), (-b[j], tau_hi[j] + c[j])):
            bound(flat, beta, gamma)
            bads.append(ca.logic_and(flat, ca.logic_and(ca.fabs(beta) <= _TINY, gamma < 0)))
    for p in range(n):  # pairs (upper-u row of joint p, lower-u row of joint m)
        for m in range(n):
            if p == m:
                continue
            (alpha_p, beta_p, gamma_p), (alpha_m, beta_m, gamma_m) = upper[p], lower[m]
            ok = ca.logic_and(moves[p], moves[m])
            B = -alpha_m * beta_p + alpha_p * beta_m
            G = -alpha_m * gamma_p + alpha_p * gamma_m
            bound(ok, B, G)
            bads.append(ca.logic_and(ok, ca.logic_and(ca.fabs(B) <= _TINY, G < 0)))
    d = 2 * step
    tops, bottoms = [], []
    for j in range(n):
        # the transition's lower row -x - 2 step u <= 0 (x_next >= 0) with an upper-u row
        alpha, beta, gamma = upper[j]
        bound(moves[j], d * beta - alpha, d * gamma)
        # its upper row x + 2 step u <= K with a lower-u row:
        # (|alpha| + 2 step beta) x <= |alpha| K + 2 step gamma
        alpha, beta, gamma = lower[j]
        B = -alpha + d * beta
        affine = _safe_div(-alpha, B) * K + _safe_div(d * gamma, B)
        tops.append(ca.if_else(ca.logic_and(moves[j], B > _TINY), affine, inf))
        bottoms.append(ca.if_else(ca.logic_and(moves[j], B < -_TINY), affine, -inf))
    top = _fmin(his + tops)
    bottom = _fmax(los + bottoms)
    bad = reduce(ca.logic_or, bads)
    fail = ca.logic_or(bad, top < bottom - 1e-9 * ca.fmax(1.0, ca.fabs(top)))
    inputs = [K, a, b, c, x_max, step, tau_hi]
    return ca.Function("backward_step", inputs, [ca.fmax(top, 0.0), fail], _SHARED)


def _forward_step(n: int) -> ca.Function:
    """One step of the forward pass: the largest acceleration whose next x stays controllable
    and within every torque row, and the x it reaches."""
    a, b, c, tau_hi = (ca.SX.sym(name, n) for name in ("a", "b", "c", "tau_hi"))
    x, K, K_next, step = (ca.SX.sym(name) for name in ("x", "K", "K_next", "step"))
    upper, _, moves = _torque_rows(a, b, c, tau_hi, n)
    xi = ca.fmin(x, K)
    limits = [(K_next - xi) / (2 * step)] + [
        ca.if_else(moves[j], _safe_div(gamma - beta * xi, alpha), ca.inf)
        for j, (alpha, beta, gamma) in enumerate(upper)
    ]
    x_next = ca.fmin(ca.fmax(xi + 2 * step * _fmin(limits), 0.0), K_next)
    inputs = [x, K, K_next, a, b, c, step, tau_hi]
    return ca.Function("forward_step", inputs, [x_next], _SHARED)


def reachable_profile_function(n: int, points: int) -> ca.Function:
    """``(a, b, c, x_max, step, tau_hi) -> (x, fail)``: the time-optimal x = sdot^2 on a grid
    of ``points`` (backward pass, then forward pass), one function to compile.

    ``a``, ``b``, ``c`` are n x points (the path-dynamics terms), ``x_max`` 1 x points (the
    speed limits' bound on x, zero at both ends), ``step`` 1 x (points - 1) the grid's
    arc-length steps, ``tau_hi`` the torque limits (n x points). ``fail`` is nonzero when no timing
    keeps the torques within their limits."""
    G = points
    a, b, c = (ca.MX.sym(name, n, G) for name in ("a", "b", "c"))
    x_max, step, tau_hi = (
        ca.MX.sym("x_max", 1, G),
        ca.MX.sym("step", 1, G - 1),
        ca.MX.sym("tau_hi", n, G),
    )
    back = list(range(G - 2, -1, -1))  # the backward pass runs from the goal to the start
    K_rev, fail = _backward_step(n).mapaccum(G - 1)(
        0.0, a[:, back], b[:, back], c[:, back], x_max[:, back], step[:, back], tau_hi[:, back]
    )
    K = ca.horzcat(K_rev[:, list(range(G - 2, -1, -1))], 0.0)  # K at points 0 .. G-1
    fwd = slice(0, G - 1)
    x_next = _forward_step(n).mapaccum(G - 1)(
        0.0, K[:, fwd], K[:, 1:], a[:, fwd], b[:, fwd], c[:, fwd], step, tau_hi[:, fwd]
    )
    x = ca.horzcat(0.0, x_next)
    return ca.Function("reachable_profile", [a, b, c, x_max, step, tau_hi], [x, ca.mmax(fail)])


@dataclass(frozen=True, eq=False)
class Timing:
    """A path's time-optimal x = sdot^2 on the retiming grid (`Retimer.timing`): its t_f,
    and its samples on the OCP's grid on demand."""

    arc: ArcPath
    sigma: np.ndarray  #: grid points, arc length
    x: np.ndarray  #: sdot^2 there
    speed: np.ndarray  #: sdot there
    dt: np.ndarray  #: time of each grid interval
    a: np.ndarray  #: the path-dynamics terms at the grid points (points x n)
    b: np.ndarray
    c: np.ndarray

    @property
    def t_f(self) -> float:
        return float(np.cumsum(self.dt)[-1])  # as `sample` adds them up

    def sample(self, N: int) -> Guess:
        """Knot states and interval torques on N equal time intervals."""
        arc, s, x, speed, a, b, c = self.arc, self.sigma, self.x, self.speed, self.a, self.b, self.c
        step = np.diff(s)
        t_grid = np.concatenate([[0.0], np.cumsum(self.dt)])
        t_f = float(t_grid[-1])
        accel = (x[1:] - x[:-1]) / (2 * step)  # constant sddot per grid interval

        def state(t: np.ndarray):
            i = np.clip(np.searchsorted(t_grid, t, side="right") - 1, 0, len(step) - 1)
            tau = t - t_grid[i]
            s_t = np.minimum(s[i] + speed[i] * tau + 0.5 * accel[i] * tau**2, s[-1])
            sd = np.maximum(speed[i] + accel[i] * tau, 0.0)
            return s_t, sd, accel[i]

        t_knots = np.linspace(0.0, t_f, N + 1)
        s_k, sd_k, _ = state(t_knots)
        q, unit, _ = arc.derivatives(s_k)
        qd = unit * sd_k[:, None]
        qd[0] = qd[-1] = 0.0
        # interval torque: the time average of tau(t) over each interval (midpoint-rule samples)
        sub = 4
        t_mid = t_knots[:-1, None] + (np.arange(sub) + 0.5)[None, :] / sub * (t_f / N)
        s_m, sd_m, sdd_m = state(t_mid.ravel())
        # the terms interpolated linearly in s between grid points, all of them at once
        n = a.shape[1]
        j = np.clip(np.searchsorted(s, s_m, side="right") - 1, 0, len(s) - 2)
        frac = np.clip((s_m - s[j]) / (s[j + 1] - s[j]), 0.0, 1.0)[:, None]
        abc = np.concatenate([a, b, c], axis=1)
        terms = abc[j] + frac * (abc[j + 1] - abc[j])
        tau = (
            terms[:, :n] * sdd_m[:, None]
            + terms[:, n : 2 * n] * (sd_m**2)[:, None]
            + terms[:, 2 * n :]
        )
        tau = tau.reshape(N, sub, -1).mean(axis=1)
        return Guess(t_f, q, qd, tau)
