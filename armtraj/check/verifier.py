"""The reference verifier: what "feasible" means everywhere in armtraj (DESIGN.md).

It ignores the trajectory's own states: it starts at rest at the problem's start, applies
the piecewise-constant torques, integrates the continuous dynamics interval by interval with
an adaptive 8th-order Runge-Kutta (DOP853, rtol 1e-10) and checks every limit and obstacle
on a dense grid with exact geometry.

The grid is where the checking starts. Between consecutive samples (a sub-interval
[s0, s1] of one constant-torque interval) every geometric and speed constraint is then
proved, so that the verdict holds for every t in [0, t_f] up to the integrator's tolerance:

1. *Enclosure.* A box B of states with s0's state + [0, h] f(B) inside B (f the dynamics,
   evaluated in interval arithmetic on the arm's CasADi expressions, H qdd = r solved by a
   preconditioned interval bound) contains the whole solution on the sub-interval
   (Picard-Lindelöf). It is then tightened by integrating from both ends, and gives boxes
   for q, qd and qdd over the sub-interval; differentiating H qdd = r once more gives a box
   for the jerk q''' (and the tool's acceleration and jerk).
2. *Bounds.* Joint speeds: the box, or the chord between the end samples plus
   max|q'''| tau (h - tau) / 2 (the interpolation error of a function with bounded second
   derivative). Tool speed likewise, with the tool's acceleration and jerk. Joint limits:
   the box, or the chord minus max|qdd| tau (h - tau) / 2. Circles: every point of link i
   moves at most V_i = sum_{j <= i} L_j max|omega_j| (omega the links' absolute angular
   speeds), so a segment's distance to a centre changes at most that fast, and the gaps
   g0, g1 at both ends prove the whole sub-interval clear when g0 + g1 >= V_i h. Body:
   the same with the vertical gap, whose rate is at most sqrt(1 + S^2) V_i (S the profile's
   largest slope), measured over the profile continued flat by V_i h past the ends of its x
   range (a point entering the range comes from there).
3. *Subdivision.* A sub-interval where a bound is not conclusive (its end samples pass but
   the bound does not) is halved at a new sample from the integrator's dense output, up to
   `VerifyConfig.max_depth` times; new samples are checked like the grid's and count in
   the report's worst values. Whatever is still inconclusive is reported as not proved,
   and the trajectory is not feasible.

All of it is vectorised over sub-intervals: one interval evaluation per step for all of
them, and only the few inconclusive ones go on to the next level.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from armtraj.arm import Arm, tool_velocity_np
from armtraj.check.tolerances import GOAL_Q_TOL, GOAL_QD_TOL, SPEED_RTOL, TORQUE_RTOL
from armtraj.geometry import body_edge_gaps, body_gaps, circle_gaps
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


@dataclass(frozen=True)
class VerifyConfig:
    """Integration accuracy, density of the check grid and limits of the proof between it."""

    rtol: float = 1e-10  #: relative tolerance of the adaptive integrator (<= 1e-9)
    atol: float = 1e-10  #: absolute tolerance
    points_per_interval: int = 21  #: check points per interval, end points included (>= 20)
    runaway_ratio: float = 50.0  #: |qd| / limit at which the simulation stops: infeasible anyway
    #: Prove every constraint between the samples (DESIGN.md). Off, only the grid is checked,
    #: as before this proof existed, and ``proved`` is False: for benchmarks and comparisons.
    prove_between: bool = True
    #: Halvings of a grid sub-interval before a bound still inconclusive is reported unproved.
    max_depth: int = 14
    #: Sub-intervals split in all, per trajectory, before the rest is reported unproved.
    max_subdivisions: int = 20000

    def __post_init__(self) -> None:
        if self.rtol > 1e-9:
            raise ValueError("VerifyConfig.rtol: DESIGN.md requires 1e-9 or tighter")
        if self.points_per_interval < 20:
            raise ValueError("VerifyConfig.points_per_interval: at least 20")
        if not 0 <= self.max_depth <= 40:
            raise ValueError("VerifyConfig.max_depth: between 0 and 40")
        if self.max_subdivisions < 0:
            raise ValueError("VerifyConfig.max_subdivisions: not negative")


@dataclass(frozen=True)
class VerifyReport:
    """Worst ratios (<= 1 is within limits) and gaps (>= 0 is clear) over the dense grid and
    the samples the proof added to it, and the outcome of the proof between samples."""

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
    #: Every sub-interval between samples decided: each constraint proved to hold on it for
    #: all t, or violated at one of its samples. False when the proof was off or gave up.
    proved: bool = False
    subdivisions: int = 0  #: sub-intervals the proof had to split to conclude

    def to_dict(self) -> dict:
        """The report as a dict (written with `armtraj.io`: non-finite numbers as null)."""
        return asdict(self)


def simulate(problem: Problem, traj: Trajectory, cfg: VerifyConfig | None = None):
    """Integrate the dynamics under the trajectory's torques: dense times and states."""
    times, states, _ = _integrate(problem, traj, cfg or VerifyConfig(), dense=False)
    return times.reshape(-1), states.reshape(-1, states.shape[-1])


def _integrate(problem: Problem, traj: Trajectory, cfg: VerifyConfig, dense: bool):
    """Grid times (N, P), states (N, P, 2n) and, with ``dense``, each interval's dense output."""
    model = problem.arm.model
    n = problem.arm.n
    vmax = np.asarray(problem.arm.velocity_limit, float)
    x = np.concatenate([np.asarray(problem.start, float), np.zeros(n)])
    times, states, sols = [], [], []
    for k in range(traj.n_intervals):
        t0, t1 = traj.t[k], traj.t[k + 1]
        grid = np.linspace(t0, t1, cfg.points_per_interval)
        tau = traj.tau[k]
        sol = _interval_ivp(model, x, tau, t0, t1, cfg, t_eval=grid, dense_output=dense)
        if not sol.success or sol.y.shape[1] != len(grid):
            raise FloatingPointError(f"integration failed in interval {k}: {sol.message}")
        times.append(grid)
        states.append(sol.y.T)
        sols.append(sol.sol)
        x = sol.y[:, -1]
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"state diverged in interval {k}")
        # A runaway arm is infeasible whatever follows, and integrating it to rtol 1e-10
        # would take minutes.
        if np.max(np.abs(x[n:]) / vmax) > cfg.runaway_ratio:
            raise FloatingPointError(
                f"speed ran away in interval {k} (over {cfg.runaway_ratio:g}x the limit)"
            )
    return np.array(times), np.array(states), sols


def _interval_ivp(model, x, tau, t0: float, t1: float, cfg: VerifyConfig, **options):
    """solve_ivp over one interval under constant ``tau``, with the verifier's integrator."""
    return solve_ivp(
        lambda _t, s: np.asarray(model.ode(s, tau)).ravel(),
        (t0, t1),
        x,
        method="DOP853",
        rtol=cfg.rtol,
        atol=cfg.atol,
        **options,
    )


def flow(
    problem: Problem,
    x: np.ndarray,
    tau: np.ndarray,
    t0: float,
    t1: float,
    cfg: VerifyConfig | None = None,
) -> np.ndarray:
    """The state at ``t1`` from ``x`` at ``t0`` under constant ``tau``, integrated exactly as
    the verifier integrates it (FloatingPointError if the integration fails or diverges)."""
    sol = _interval_ivp(problem.arm.model, x, tau, t0, t1, cfg or VerifyConfig())
    if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
        raise FloatingPointError(sol.message)
    return sol.y[:, -1]


def verify(problem: Problem, traj: Trajectory, cfg: VerifyConfig | None = None) -> VerifyReport:
    """Check a trajectory against the problem in continuous time (see module docstring).

    Only ``traj.t`` and ``traj.tau`` are used (the states are re-simulated; status, method
    and the rest are metadata), so a foreign trajectory verifies like one of ours.
    """
    cfg = cfg or VerifyConfig()
    nan = float("nan")
    structural = _structural_problem(problem, traj)
    t_f = traj.t_f if len(traj.t) else nan
    if structural:
        return VerifyReport(False, structural, t_f, nan, nan, None, None, None, None, nan, nan)
    try:
        times, states, sols = _integrate(problem, traj, cfg, dense=cfg.prove_between)
    except FloatingPointError as err:
        return VerifyReport(
            False, f"simulation: {err}", t_f, nan, nan, None, None, None, None, nan, nan
        )
    N, P = times.shape
    samples = _Samples.measure(
        problem, times.reshape(-1), np.repeat(np.arange(N), P), states.reshape(N * P, -1), traj
    )
    subdivisions, unproved = 0, {}
    if cfg.prove_between:
        grid = np.arange(N * P).reshape(N, P)
        samples, subdivisions, unproved = _Proof(problem, traj, cfg, sols).run(
            samples, grid[:, :-1].ravel(), grid[:, 1:].ravel()
        )

    arm = problem.arm
    n = arm.n
    q = samples.x[:, :n]
    torque_ratio = float(np.max(np.abs(traj.tau) / np.asarray(arm.torque_limit)))
    speed_ratio = float(np.max(samples.speed))
    tool_ratio = None
    if samples.tool is not None:
        tool_ratio = float(np.max(np.linalg.norm(samples.tool, axis=-1)) / problem.tool_speed_limit)
    circle_gap = None if samples.circle is None else float(samples.circle.min())
    body_gap = None
    if samples.body is not None:
        body_gap = float(np.min(samples.body))
        body_gap = body_gap if np.isfinite(body_gap) else None
    joint_gap = None
    if arm.joint_limits is not None:
        lo, hi = np.asarray(arm.joint_limits).T
        joint_gap = float(np.min(np.minimum(q - lo, hi - q)))
    end = states[-1, -1]
    goal_q = float(np.max(np.abs(end[:n] - np.asarray(problem.goal))))
    goal_qd = float(np.max(np.abs(end[n:])))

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
    if unproved:
        names = ", ".join(sorted(unproved))
        first = min(unproved.values())
        failures.append(f"not proved between samples: {names} (first near t={first:.6f} s)")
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
        proved=cfg.prove_between and not unproved,
        subdivisions=subdivisions,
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


# --------------------------------------------------------------------------------------
# Samples: the grid and the points the proof adds, each measured once.


@dataclass(frozen=True)
class _Samples:
    """Simulated states at sample times with everything the checks need at them."""

    t: np.ndarray  #: (S,) times
    k: np.ndarray  #: (S,) interval each sample belongs to (its torque)
    x: np.ndarray  #: (S, 2n) states
    f: np.ndarray  #: (S, 2n) state derivatives under the interval's torque
    speed: np.ndarray  #: (S, n) |qd| / limit
    tool: np.ndarray | None  #: (S, 2) tool velocity, with a tool speed limit
    circle: np.ndarray | None  #: (S, n, C) link-to-circle gaps, with circles
    body: np.ndarray | None  #: (S, n) link gaps over the body profile, with a body

    @classmethod
    def measure(cls, problem: Problem, t, k, x, traj: Trajectory) -> _Samples:
        arm, n = problem.arm, problem.arm.n
        q, qd = x[:, :n], x[:, n:]
        f = np.asarray(arm.model.ode(x.T, traj.tau[k].T)).T.reshape(x.shape)
        return cls(
            t=t,
            k=k,
            x=x,
            f=f,
            speed=np.abs(qd) / np.asarray(arm.velocity_limit, float),
            tool=None if problem.tool_speed_limit is None else tool_velocity_np(arm, q, qd),
            circle=circle_gaps(arm, q, problem.circles_array) if problem.circles else None,
            body=None if problem.body is None else body_gaps(arm, q, problem.body),
        )

    def __add__(self, other: _Samples) -> _Samples:
        def cat(a, b):
            return None if a is None else np.concatenate([a, b])

        return _Samples(*(cat(getattr(self, k), getattr(other, k)) for k in _SAMPLE_FIELDS))


_SAMPLE_FIELDS = ("t", "k", "x", "f", "speed", "tool", "circle", "body")


# --------------------------------------------------------------------------------------
# The proof between samples.


class _Proof:
    """Decides every sub-interval between samples, splitting those not yet decided."""

    def __init__(self, problem: Problem, traj: Trajectory, cfg: VerifyConfig, sols):
        self.problem, self.traj, self.cfg, self.sols = problem, traj, cfg, sols
        self.arm = problem.arm
        self.bounds = _bounds_model(problem.arm)
        self.vmax = np.asarray(self.arm.velocity_limit, float)
        body = problem.body
        self.body_rate = 1.0 if body is None else float(np.hypot(1.0, body.max_abs_slope()))

    def run(self, samples: _Samples, ia: np.ndarray, ib: np.ndarray):
        """Returns all samples (grid first), the number of splits, and for each constraint
        left unproved the earliest time where it was."""
        depth = 0
        splits = 0
        unproved: dict[str, float] = {}
        while len(ia):
            open_, names = self._undecided(samples, ia, ib)
            if not open_.any():
                break
            if depth >= self.cfg.max_depth or splits + open_.sum() > self.cfg.max_subdivisions:
                for name, mask in names.items():
                    hit = open_ & mask
                    if hit.any():
                        unproved[name] = float(samples.t[ia[hit]].min())
                break
            ia, ib = ia[open_], ib[open_]
            splits += len(ia)
            k = samples.k[ia]
            tm = 0.5 * (samples.t[ia] + samples.t[ib])
            xm = np.empty((len(ia), samples.x.shape[1]))
            for kk in np.unique(k):
                sel = k == kk
                xm[sel] = self.sols[kk](tm[sel]).T
            first = len(samples.t)
            samples = samples + _Samples.measure(self.problem, tm, k, xm, self.traj)
            im = np.arange(first, first + len(ia))
            ia, ib = np.concatenate([ia, im]), np.concatenate([im, ib])
            depth += 1
        return samples, splits, unproved

    def _undecided(self, s: _Samples, ia: np.ndarray, ib: np.ndarray):
        """Which sub-intervals [ia, ib] are not yet decided, and by which constraint."""
        problem, arm, n = self.problem, self.arm, self.arm.n
        h = s.t[ib] - s.t[ia]
        tau = self.traj.tau[s.k[ia]]
        enc = self.bounds.enclose(s.x[ia], s.x[ib], s.f[ia], s.f[ib], h, tau)
        names: dict[str, np.ndarray] = {}
        tol = 1 + SPEED_RTOL

        # Joint speeds: the box, else the chord plus the jerk's interpolation error.
        ends = (s.speed[ia] <= tol) & (s.speed[ib] <= tol)
        box = np.maximum(-enc.qd_lo, enc.qd_hi) / self.vmax
        need = ends & ~(box <= tol)
        rows = np.flatnonzero(need.any(axis=1) & enc.ok)
        if len(rows):
            jerk = self.bounds.jerk(enc, rows)
            qd_a, qd_b = s.x[ia[rows], n:], s.x[ib[rows], n:]
            m3 = np.maximum(-jerk.q3_lo, jerk.q3_hi)
            hr = h[rows, None]
            top = _chord_max(qd_a, qd_b, m3, hr)
            bottom = -_chord_max(-qd_a, -qd_b, m3, hr)
            second = np.maximum(top, -bottom) / self.vmax
            need[rows] &= ~(second <= tol)
        names["joint speed"] = need.any(axis=1)  # (a failed enclosure's box is infinite)
        open_ = names["joint speed"].copy()

        # Every point of link i moves at most V_i (m/s).
        omega_lo, omega_hi = np.cumsum(enc.qd_lo, axis=1), np.cumsum(enc.qd_hi, axis=1)
        omega = np.maximum(-omega_lo, omega_hi)
        V = np.cumsum(np.asarray(arm.lengths) * omega, axis=1)  # (m, n)
        V = np.where(enc.ok[:, None], V, np.inf)

        if s.tool is not None:
            limit = problem.tool_speed_limit * tol
            va = np.linalg.norm(s.tool[ia], axis=1)
            vb = np.linalg.norm(s.tool[ib], axis=1)
            ends = (va <= limit) & (vb <= limit)
            need = ends & ~(V[:, -1] <= limit)  # every tool speed is at most V of the last link
            rows = np.flatnonzero(need & enc.ok)
            if len(rows):
                jerk = self.bounds.jerk(enc, rows, tool=True)
                acc = np.hypot(*np.maximum(-jerk.acc_lo, jerk.acc_hi).T)
                jt = np.hypot(*np.maximum(-jerk.tool_jerk_lo, jerk.tool_jerk_hi).T)
                hr = h[rows]
                bound = np.minimum(
                    0.5 * (va[rows] + vb[rows] + acc * hr),
                    np.maximum(va[rows], vb[rows]) + jt * hr**2 / 8,
                )
                need[rows] = ~(bound <= limit)
            names["tool speed"] = need
            open_ |= need

        if s.circle is not None:
            ga, gb = s.circle[ia], s.circle[ib]  # (m, n, C)
            ends = (ga >= 0) & (gb >= 0)
            clear = (ga + gb >= V[:, :, None] * h[:, None, None]) & enc.ok[:, None, None]
            names["circle clearance"] = (ends & ~clear).any(axis=(1, 2))
            open_ |= names["circle clearance"]

        if s.body is not None:
            body = problem.body
            ends = (s.body[ia] >= 0) & (s.body[ib] >= 0)
            reach = V * h[:, None]
            reach_f = np.where(np.isfinite(reach), reach, 1.0)
            ga = np.minimum(s.body[ia], body_edge_gaps(arm, s.x[ia, :n], body, reach_f))
            gb = np.minimum(s.body[ib], body_edge_gaps(arm, s.x[ib, :n], body, reach_f))
            clear = (ga >= 0) & (gb >= 0) & (ga + gb >= self.body_rate * reach)
            clear &= enc.ok[:, None]
            names["body clearance"] = (ends & ~clear).any(axis=1)
            open_ |= names["body clearance"]

        if arm.joint_limits is not None:
            lo, hi = np.asarray(arm.joint_limits, float).T
            qa, qb = s.x[ia, :n], s.x[ib, :n]
            ends = (np.minimum(qa, qb) >= lo) & (np.maximum(qa, qb) <= hi)
            m2 = np.maximum(-enc.qdd_lo, enc.qdd_hi)
            hr = h[:, None]
            top = np.minimum(enc.q_hi, _chord_max(qa, qb, m2, hr))
            bottom = np.maximum(enc.q_lo, -_chord_max(-qa, -qb, m2, hr))
            inside = (bottom >= lo) & (top <= hi) & enc.ok[:, None]
            names["joint limits"] = (ends & ~inside).any(axis=1)
            open_ |= names["joint limits"]
        return open_, names


def _chord_max(a: np.ndarray, b: np.ndarray, m: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Upper bound on [0, h] of a function with values a, b at the ends and |g''| <= m:
    the max of the chord plus m tau (h - tau) / 2 (the linear interpolation error bound)."""
    slope = (b - a) / h
    c = 0.5 * m
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.clip(0.5 * h + slope / (2 * c), 0.0, h)
    tau = np.where(c > 0, tau, 0.0)
    inner = a + slope * tau + c * tau * (h - tau)
    return np.maximum(np.maximum(a, b), np.where(np.isfinite(inner), inner, np.inf))


# --------------------------------------------------------------------------------------
# Interval arithmetic on the arm's dynamics.


@dataclass
class _Enclosure:
    """Boxes containing the solution over each sub-interval (ok rows only)."""

    ok: np.ndarray  #: (m,) the enclosure was proved
    q_lo: np.ndarray
    q_hi: np.ndarray
    qd_lo: np.ndarray
    qd_hi: np.ndarray
    qdd_lo: np.ndarray
    qdd_hi: np.ndarray
    H_lo: np.ndarray  #: (m, n, n) mass matrix box
    H_hi: np.ndarray


@dataclass
class _Jerk:
    q3_lo: np.ndarray
    q3_hi: np.ndarray
    acc_lo: np.ndarray | None = None  #: tool acceleration box (m, 2)
    acc_hi: np.ndarray | None = None
    tool_jerk_lo: np.ndarray | None = None  #: tool jerk box (m, 2)
    tool_jerk_hi: np.ndarray | None = None


class _BoundsModel:
    """The dynamics of one arm in interval arithmetic, vectorised over boxes."""

    #: Rounds of widening before an enclosure that does not close is given up (the
    #: sub-interval is then split).
    ITERATIONS = 6

    def __init__(self, arm: Arm):
        model = arm.model
        n = self.n = arm.n
        q, qd, qdd, q3 = (ca.SX.sym(name, n) for name in ("q", "qd", "qdd", "q3"))
        tau = ca.SX.sym("tau", n)
        H, C = _relative_mass_matrix_and_coriolis(arm, q, qd)
        _check_same_dynamics(arm, ca.Function("HC", [q, qd], [H, C]))
        r = tau - C - model.gravity(q)
        # d/dt (H qdd) = d/dt r  =>  H q''' = r' - H' qdd = w.
        w = ca.jtimes(r, q, qd) + ca.jtimes(r, qd, qdd) - ca.jtimes(H @ qdd, q, qd)
        # The tool's acceleration and jerk in link 1's frame (q[0] = 0): the same norms as in
        # the world frame, without the spurious spread of the absolute angle's box.
        v = model.tool_velocity(q, qd)
        acc = ca.jtimes(v, q, qd) + ca.jtimes(v, qd, qdd)
        jerk = ca.jtimes(acc, q, qd) + ca.jtimes(acc, qd, qdd) + ca.jtimes(acc, qdd, q3)
        base = ca.vertcat(0, q[1:]) if n > 1 else ca.SX(1, 1)
        acc, jerk = (ca.substitute(e, q, base) for e in (acc, jerk))
        dense = ca.densify
        self.field_fn = _IntervalFunction(
            ca.Function("field", [q, qd, tau], [dense(ca.vec(H)), dense(r)])
        )
        self.jerk_fn = _IntervalFunction(ca.Function("jerk", [q, qd, qdd], [dense(w)]))
        self.tool_fn = _IntervalFunction(
            ca.Function("tool", [q, qd, qdd, q3], [dense(acc), dense(jerk)])
        )

    def _field(self, lo: np.ndarray, hi: np.ndarray, tau: np.ndarray):
        """Boxes of qdd (and H) over boxes of states [lo, hi] (m, 2n)."""
        n = self.n
        (H_lo, H_hi), (r_lo, r_hi) = self.field_fn(
            (lo[:, :n], hi[:, :n]), (lo[:, n:], hi[:, n:]), (tau, tau)
        )
        H_lo, H_hi = H_lo.reshape(-1, n, n), H_hi.reshape(-1, n, n)
        qdd_lo, qdd_hi, good = _interval_solve(H_lo, H_hi, r_lo, r_hi)
        return qdd_lo, qdd_hi, H_lo, H_hi, good

    def enclose(self, xa, xb, fa, fb, h, tau) -> _Enclosure:
        n = self.n
        m = len(h)
        hh = h[:, None]
        tiny = 1e-12 * (1.0 + np.abs(xa))
        pad = hh * np.abs(fb - fa) + tiny
        lo = np.minimum(xa, xb) - pad
        hi = np.maximum(xa, xb) + pad
        ok = np.zeros(m, bool)
        todo = np.arange(m)
        F_lo, F_hi = np.zeros((m, 2 * n)), np.zeros((m, 2 * n))
        # Picard-Lindelöf: if xa + [0, h] f(B) lies in B, the solution on [0, h] stays in B.
        for _ in range(self.ITERATIONS):
            B_lo, B_hi = lo[todo], hi[todo]
            qdd_lo, qdd_hi, _, _, good = self._field(B_lo, B_hi, tau[todo])
            f_lo = np.concatenate([B_lo[:, n:], qdd_lo], axis=1)
            f_hi = np.concatenate([B_hi[:, n:], qdd_hi], axis=1)
            e_lo = xa[todo] + hh[todo] * np.minimum(f_lo, 0.0)
            e_hi = xa[todo] + hh[todo] * np.maximum(f_hi, 0.0)
            inside = good & np.all(e_lo >= B_lo, axis=1) & np.all(e_hi <= B_hi, axis=1)
            done = todo[inside]
            ok[done] = True
            F_lo[done], F_hi[done] = f_lo[inside], f_hi[inside]
            rest = ~inside & good
            todo = todo[rest]
            if not len(todo):
                break
            # Epsilon inflation of the image (not of B: that would grow B without end).
            w_lo, w_hi = e_lo[rest], e_hi[rest]
            grow = 0.25 * (w_hi - w_lo) + tiny[todo]
            lo[todo], hi[todo] = w_lo - grow, w_hi + grow
        rows = np.flatnonzero(ok)
        E_lo, E_hi = lo[rows], hi[rows]
        f_lo, f_hi = F_lo[rows], F_hi[rows]
        xa, xb, hh, tau_r = xa[rows], xb[rows], hh[rows], tau[rows]
        # Tighten, integrating from both ends: x(t) in xa + [0, h] F and in xb - [0, h] F.
        for _ in range(2):
            new_lo = np.maximum(xa + hh * np.minimum(f_lo, 0.0), xb - hh * np.maximum(f_hi, 0.0))
            new_hi = np.minimum(xa + hh * np.maximum(f_hi, 0.0), xb - hh * np.minimum(f_lo, 0.0))
            E_lo, E_hi = np.maximum(E_lo, new_lo), np.minimum(E_hi, new_hi)
            E_lo, E_hi = np.minimum(E_lo, E_hi), np.maximum(E_lo, E_hi)  # rounding only
            qdd_lo, qdd_hi, H_lo, H_hi, good = self._field(E_lo, E_hi, tau_r)
            f_lo = np.concatenate([E_lo[:, n:], qdd_lo], axis=1)
            f_hi = np.concatenate([E_hi[:, n:], qdd_hi], axis=1)
        ok[rows] = good
        full = lambda a, fill: _scatter(a, rows, m, fill)  # noqa: E731
        nn = np.full((n, n), np.nan)
        return _Enclosure(
            ok=ok,
            q_lo=full(E_lo[:, :n], -np.inf),
            q_hi=full(E_hi[:, :n], np.inf),
            qd_lo=full(E_lo[:, n:], -np.inf),
            qd_hi=full(E_hi[:, n:], np.inf),
            qdd_lo=full(qdd_lo, -np.inf),
            qdd_hi=full(qdd_hi, np.inf),
            H_lo=full(H_lo, nn),
            H_hi=full(H_hi, nn),
        )

    def jerk(self, enc: _Enclosure, rows: np.ndarray, tool: bool = False) -> _Jerk:
        """Boxes of q''' (and of the tool's acceleration and jerk) over the enclosure."""
        box = [(getattr(enc, f"{v}_lo")[rows], getattr(enc, f"{v}_hi")[rows]) for v in _QV]
        ((w_lo, w_hi),) = self.jerk_fn(*box)
        q3_lo, q3_hi, good = _interval_solve(enc.H_lo[rows], enc.H_hi[rows], w_lo, w_hi)
        q3_lo = np.where(good[:, None], q3_lo, -np.inf)
        q3_hi = np.where(good[:, None], q3_hi, np.inf)
        out = _Jerk(q3_lo, q3_hi)
        if tool:
            (a_lo, a_hi), (j_lo, j_hi) = self.tool_fn(*box, (q3_lo, q3_hi))
            out.acc_lo, out.acc_hi, out.tool_jerk_lo, out.tool_jerk_hi = a_lo, a_hi, j_lo, j_hi
        return out


_QV = ("q", "qd", "qdd")


def _relative_mass_matrix_and_coriolis(arm: Arm, q: ca.SX, qd: ca.SX):
    """H(q) and C(q, qd) written in the links' relative angles only, each a sum of terms
    mu cos(phi_a - phi_b) (and their derivatives), so that interval arithmetic on them is
    tight: the form the Lagrangian takes in absolute angular speeds omega = S qd,
    T = omega^T M omega / 2 with M_ab = mu_ab cos(phi_a - phi_b) + I_a [a = b]."""
    n = arm.n
    L, c, m, inertia = arm.lengths, arm.com, arm.mass, arm.inertia

    def arm_of(link: int, k: int) -> float:  # lever of link k's rotation on link's centre
        return L[k] if k < link else c[link]

    M = ca.SX.zeros(n, n)
    for a in range(n):
        for b in range(n):
            mu = sum(m[j] * arm_of(j, a) * arm_of(j, b) for j in range(max(a, b), n))
            theta = ca.sum1(q[min(a, b) + 1 : max(a, b) + 1]) if a != b else 0
            M[a, b] = mu * ca.cos(theta) + (inertia[a] if a == b else 0.0)
    S = ca.SX(np.tril(np.ones((n, n))))
    H = S.T @ M @ S
    C = ca.jacobian(H @ qd, q) @ qd - ca.gradient(0.5 * ca.dot(qd, H @ qd), q)
    return H, C


def _check_same_dynamics(arm: Arm, hc: ca.Function) -> None:
    """The relative form must be the arm model's H and C (checked at random states)."""
    rng = np.random.default_rng(0)
    n = arm.n
    for _ in range(4):
        q, qd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-5, 5, n)
        H, C = (np.asarray(v) for v in hc(q, qd))
        H0 = np.asarray(arm.model.mass_matrix(q))
        C0 = np.asarray(arm.model.coriolis(q, qd))
        scale = np.abs(H0).max() * (1 + np.abs(qd).max() ** 2)
        if np.abs(H - H0).max() > 1e-12 * scale or np.abs(C - C0).max() > 1e-12 * scale:
            raise AssertionError("verifier: the relative-angle dynamics differ from arm.model")


def _scatter(a: np.ndarray, rows: np.ndarray, m: int, fill) -> np.ndarray:
    out = np.empty((m,) + a.shape[1:])
    out[...] = fill
    out[rows] = a
    return out


@lru_cache(maxsize=32)
def _bounds_model(arm: Arm) -> _BoundsModel:
    return _BoundsModel(arm)


def _interval_solve(H_lo, H_hi, r_lo, r_hi):
    """Boxes containing H^-1 r for every H in [H_lo, H_hi] (m, n, n), r in [r_lo, r_hi] (m, n).

    With A ~ inv(mid H) and x0 = A mid(r), y = x - x0 satisfies y = A (r - H x0) + (I - A H) y,
    so |y| <= z + |E| |y| with z >= |A (r - H x0)| and |E| >= |I - A H|; when |E|'s largest
    row sum e is below 1, max |y| <= max z / (1 - e). ``good`` is False where that fails.
    """
    m, n, _ = H_lo.shape
    Hc, Hr = 0.5 * (H_lo + H_hi), 0.5 * (H_hi - H_lo)
    rc, rr = 0.5 * (r_lo + r_hi), 0.5 * (r_hi - r_lo)
    finite = np.isfinite(Hc).all(axis=(1, 2)) & np.isfinite(Hr).all(axis=(1, 2))
    finite &= np.isfinite(rc).all(axis=1) & np.isfinite(rr).all(axis=1)
    eye = np.eye(n)
    Hc = np.where(finite[:, None, None], Hc, eye)
    Hr = np.where(finite[:, None, None], Hr, 0.0)
    rc = np.where(finite[:, None], rc, 0.0)
    rr = np.where(finite[:, None], rr, 0.0)
    try:
        A = np.linalg.inv(Hc)
    except np.linalg.LinAlgError:
        A = np.linalg.pinv(Hc)
    x0 = np.einsum("mij,mj->mi", A, rc)
    rho_c = rc - np.einsum("mij,mj->mi", Hc, x0)
    rho_r = rr + np.einsum("mij,mj->mi", Hr, np.abs(x0))
    absA = np.abs(A)
    z = np.abs(np.einsum("mij,mj->mi", A, rho_c)) + np.einsum("mij,mj->mi", absA, rho_r)
    E = np.abs(eye - A @ Hc) + absA @ Hr
    rows = E.sum(axis=2)
    e = rows.max(axis=1)
    good = finite & (e < 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        norm = z.max(axis=1) / (1.0 - e)
    y = z + rows * norm[:, None]
    y = np.where(good[:, None] & np.isfinite(y), y, np.inf)
    good &= np.isfinite(y).all(axis=1)
    return x0 - y, x0 + y, good


class _IntervalFunction:
    """A CasADi SX function evaluated on boxes (natural interval extension), vectorised.

    Arguments and results are (lo, hi) pairs of arrays (m, nnz); the instructions are run
    one by one on whole arrays. Rounding is not directed: enclosures hold up to the
    floating-point error, far below the integrator's tolerance.
    """

    def __init__(self, f: ca.Function):
        self.n_out = f.n_out()
        self.sizes = [f.nnz_out(i) for i in range(self.n_out)]
        self.sz_w = f.sz_w()
        self.program = []
        for k in range(f.n_instructions()):
            op = f.instruction_id(k)
            if op not in _OPS:
                raise NotImplementedError(f"interval arithmetic: CasADi op {op} in {f.name()}")
            const = f.instruction_constant(k) if op == ca.OP_CONST else None
            self.program.append(
                (op, tuple(f.instruction_input(k)), tuple(f.instruction_output(k)), const)
            )

    def __call__(self, *args):
        m = len(args[0][0])
        lo: list = [None] * self.sz_w
        hi: list = [None] * self.sz_w
        out_lo = [np.zeros((m, s)) for s in self.sizes]
        out_hi = [np.zeros((m, s)) for s in self.sizes]
        for op, i, o, c in self.program:
            if op == ca.OP_CONST:
                lo[o[0]] = hi[o[0]] = c
            elif op == ca.OP_INPUT:
                a_lo, a_hi = args[i[0]]
                lo[o[0]], hi[o[0]] = a_lo[:, i[1]], a_hi[:, i[1]]
            elif op == ca.OP_OUTPUT:
                out_lo[o[0]][:, o[1]] = lo[i[0]]
                out_hi[o[0]][:, o[1]] = hi[i[0]]
            else:
                r = _OPS[op](lo[i[0]], hi[i[0]], *((lo[i[1]], hi[i[1]]) if len(i) > 1 else ()))
                lo[o[0]], hi[o[0]] = r
        return list(zip(out_lo, out_hi, strict=True))


def _add(al, ah, bl, bh):
    return al + bl, ah + bh


def _sub(al, ah, bl, bh):
    return al - bh, ah - bl


def _mul(al, ah, bl, bh):
    if isinstance(al, float):
        al, ah, bl, bh = bl, bh, al, ah
    if isinstance(bl, float):
        return (al * bl, ah * bl) if bl >= 0 else (ah * bl, al * bl)
    p1, p2, p3, p4 = al * bl, al * bh, ah * bl, ah * bh
    return np.minimum(np.minimum(p1, p2), np.minimum(p3, p4)), np.maximum(
        np.maximum(p1, p2), np.maximum(p3, p4)
    )


def _div(al, ah, bl, bh):
    if isinstance(bl, float):
        return _mul(al, ah, 1.0 / bl, 1.0 / bl)
    safe = (bl > 0) | (bh < 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = _mul(al, ah, 1.0 / bh, 1.0 / bl)
    return np.where(safe, lo, -np.inf), np.where(safe, hi, np.inf)


def _neg(al, ah):
    return -ah, -al


def _twice(al, ah):
    return 2 * al, 2 * ah


def _sq(al, ah):
    if isinstance(al, float):
        return al * al, al * al
    a2, b2 = al * al, ah * ah
    lo = np.where(al > 0, a2, np.where(ah < 0, b2, 0.0))
    return lo, np.maximum(a2, b2)


def _sqrt(al, ah):
    return np.sqrt(np.maximum(al, 0.0)), np.sqrt(np.maximum(ah, 0.0))


def _cos(al, ah):
    if isinstance(al, float):
        return np.cos(al), np.cos(ah)
    two_pi = 2 * np.pi
    c_lo, c_hi = np.cos(al), np.cos(ah)
    lo, hi = np.minimum(c_lo, c_hi), np.maximum(c_lo, c_hi)
    wide = ah - al >= two_pi
    has_max = wide | (np.floor(ah / two_pi) >= np.ceil(al / two_pi))
    has_min = wide | (np.floor((ah - np.pi) / two_pi) >= np.ceil((al - np.pi) / two_pi))
    return np.where(has_min, -1.0, lo), np.where(has_max, 1.0, hi)


def _sin(al, ah):
    return _cos(al - 0.5 * np.pi, ah - 0.5 * np.pi)


_OPS = {
    ca.OP_CONST: None,
    ca.OP_INPUT: None,
    ca.OP_OUTPUT: None,
    ca.OP_ADD: _add,
    ca.OP_SUB: _sub,
    ca.OP_MUL: _mul,
    ca.OP_DIV: _div,
    ca.OP_NEG: _neg,
    ca.OP_TWICE: _twice,
    ca.OP_SQ: _sq,
    ca.OP_SQRT: _sqrt,
    ca.OP_COS: _cos,
    ca.OP_SIN: _sin,
}
