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
(Fourier-Motzkin), so a pass is a short loop over scalars.

The planner uses it on the network's predicted path: the prediction's geometry is kept and
its timing replaced by the fastest one the limits allow. The optimal trajectory is the fastest
timing of its own path, so the remaining gap comes from the path's error alone.
"""

from __future__ import annotations

from dataclasses import dataclass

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


class Retimer:
    """Retiming for one arm; its path-dynamics function is built once and reused."""

    def __init__(self, arm: Arm, config: RetimeConfig | None = None):
        self.config = config or RetimeConfig()
        self.arm = arm
        n = arm.n
        model = arm.model
        q, dq, ddq = (ca.SX.sym(name, n) for name in ("q", "dq", "ddq"))
        H = model.mass_matrix(q)
        a = H @ dq
        b = H @ ddq + model.coriolis(q, dq)
        c = model.gravity(q)
        v = model.tool_velocity(q, dq)
        terms = ca.Function("path_terms", [q, dq, ddq], [a, b, c, ca.dot(v, v)])
        self._terms = BufferedFunction(compiled(terms.map(self.config.grid + 1)))

    def retime(self, problem, path: BSpline, N: int) -> Guess | None:
        """The fastest timing of ``path`` (a spline on s in [0, 1]) within the limits, sampled
        on N equal time intervals. None when no timing keeps the torques within their limits.
        """
        cfg = self.config
        arc = ArcPath(path)
        if arc.length < 1e-9:
            return None
        sigma = np.linspace(0.0, arc.length, cfg.grid + 1)
        q, dq, ddq = arc.derivatives(sigma)
        a, b, c, tool2 = (m.T for m in self._terms(q.T, dq.T, ddq.T))
        if not all(np.all(np.isfinite(m)) for m in (a, b, c, tool2)):
            return None

        arm = self.arm
        tau_hi = np.asarray(arm.torque_limit) * (1 - cfg.torque_margin)
        vmax = np.asarray(arm.velocity_limit) * (1 - cfg.speed_margin)
        with np.errstate(divide="ignore"):
            x_max = np.min((vmax / np.abs(dq)) ** 2, axis=1)
            if problem.tool_speed_limit is not None:
                vtool = problem.tool_speed_limit * (1 - cfg.speed_margin)
                x_max = np.minimum(x_max, vtool**2 / tool2.ravel())
        x_max[[0, -1]] = 0.0  # rest at both ends
        step = np.diff(sigma)
        x = _reachable_profile(a, b, c, tau_hi, x_max, step)
        if x is None:
            return None
        return _sample(arc, sigma, x, step, a, b, c, N)


def _bounds_without_transition(a, b, c, tau_hi, x_max, step):
    """Per grid point: the x-bounds implied by the torque limits alone (u eliminated), and the
    affine bounds x <= slope * K + offset from pairing torque rows with the transition row
    x + 2 step u <= K (K: the next point's controllable bound)."""
    # Rows alpha u + beta x <= gamma: upper and lower torque limits of every joint.
    alpha = np.concatenate([a, -a], axis=1)
    beta = np.concatenate([b, -b], axis=1)
    gamma = np.concatenate([tau_hi - c, tau_hi + c], axis=1)
    G, R = alpha.shape
    hi = np.minimum(x_max, 1e12)
    lo = np.zeros(G)
    tiny = 1e-12
    pos, neg = alpha > tiny, alpha < -tiny
    flat = ~(pos | neg)
    # rows without u act on x directly
    with np.errstate(divide="ignore", invalid="ignore"):
        direct = np.where(flat & (beta > 0), gamma / beta, np.inf).min(axis=1)
        hi = np.minimum(hi, direct)
        direct_lo = np.where(flat & (beta < 0), gamma / beta, -np.inf).max(axis=1)
        lo = np.maximum(lo, direct_lo)
        bad = np.any(flat & (np.abs(beta) <= tiny) & (gamma < 0), axis=1)
        # pairs (upper-u row p, lower-u row m): |alpha_m| row_p + alpha_p row_m
        for p in range(R):
            for m in range(R):
                ok = pos[:, p] & neg[:, m]
                B = -alpha[:, m] * beta[:, p] + alpha[:, p] * beta[:, m]
                Gm = -alpha[:, m] * gamma[:, p] + alpha[:, p] * gamma[:, m]
                hi = np.where(ok & (tiny < B), np.minimum(hi, Gm / B), hi)
                lo = np.where(ok & (-tiny > B), np.maximum(lo, Gm / B), lo)
                bad |= ok & (np.abs(B) <= tiny) & (Gm < 0)
        # the transition's lower row -x - 2 step u <= 0 (x_next >= 0) with each upper-u row
        d = 2 * step[:, None]
        B = d * beta[:-1] - alpha[:-1]
        Gm = d * gamma[:-1]
        okp = pos[:-1]
        hi[:-1] = np.minimum(hi[:-1], np.where(okp & (tiny < B), Gm / B, np.inf).min(axis=1))
        lo[:-1] = np.maximum(lo[:-1], np.where(okp & (-tiny > B), Gm / B, -np.inf).max(axis=1))
        # the transition's upper row x + 2 step u <= K with each lower-u row m:
        # (|alpha_m| + 2 step beta_m) x <= |alpha_m| K + 2 step gamma_m
        B = -alpha[:-1] + d * beta[:-1]
        slope = np.where(neg[:-1], -alpha[:-1] / np.where(B == 0, 1, B), 0.0)
        offset = np.where(neg[:-1], d * gamma[:-1] / np.where(B == 0, 1, B), 0.0)
        upper_k = neg[:-1] & (tiny < B)
        lower_k = neg[:-1] & (-tiny > B)
    return hi, lo, bad, slope, offset, upper_k, lower_k, alpha, beta, gamma


def _reachable_profile(a, b, c, tau_hi, x_max, step) -> np.ndarray | None:
    """The time-optimal x = sdot^2 at every grid point (backward then forward pass)."""
    hi, lo, bad, slope, offset, upper_k, lower_k, alpha, beta, gamma = _bounds_without_transition(
        a, b, c, tau_hi, x_max, step
    )
    G = len(hi)
    # Scalar loops over Python lists: numpy's per-element overhead would dominate here.
    tops = [
        [(s, o) for s, o, use in zip(sl, of, up, strict=True) if use]
        for sl, of, up in zip(slope.tolist(), offset.tolist(), upper_k.tolist(), strict=True)
    ]
    bottoms = [
        [(s, o) for s, o, use in zip(sl, of, lw, strict=True) if use]
        for sl, of, lw in zip(slope.tolist(), offset.tolist(), lower_k.tolist(), strict=True)
    ]
    hi_l, lo_l, bad_l = hi.tolist(), lo.tolist(), bad.tolist()
    K = [0.0] * G  # largest x from which the goal is still reached at rest
    for i in range(G - 2, -1, -1):
        k_next = K[i + 1]
        top = min([hi_l[i]] + [s * k_next + o for s, o in tops[i]])
        bottom = max([lo_l[i]] + [s * k_next + o for s, o in bottoms[i]])
        if bad_l[i] or top < bottom - 1e-9 * max(1.0, abs(top)):
            return None
        K[i] = max(top, 0.0)
    # forward: the largest acceleration whose next x stays controllable
    accel_rows = [
        [(al, be, ga) for al, be, ga in zip(ar, br, gr, strict=True) if al > 1e-12]
        for ar, br, gr in zip(alpha.tolist(), beta.tolist(), gamma.tolist(), strict=True)
    ]
    steps = step.tolist()
    x = [0.0] * G
    for i in range(G - 1):
        xi = min(x[i], K[i])
        u = min(
            [(K[i + 1] - xi) / (2 * steps[i])]
            + [(ga - be * xi) / al for al, be, ga in accel_rows[i]]
        )
        x[i + 1] = min(max(xi + 2 * steps[i] * u, 0.0), K[i + 1])
    return np.array(x)


def _sample(arc: ArcPath, s, x, step, a, b, c, N: int) -> Guess | None:
    """Knot states and interval torques on N equal time intervals of the retimed path."""
    speed = np.sqrt(np.maximum(x, 0.0))
    dt = 2 * step / np.maximum(speed[:-1] + speed[1:], 1e-12)
    if not np.all(np.isfinite(dt)) or np.any(dt > 1e3):
        return None
    t_grid = np.concatenate([[0.0], np.cumsum(dt)])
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
    w = np.interp(s_m, s, np.arange(len(s)))  # fractional grid index: interpolate the terms
    terms = [
        np.stack([np.interp(w, np.arange(len(s)), m[:, j]) for j in range(m.shape[1])], 1)
        for m in (a, b, c)
    ]
    tau = terms[0] * sdd_m[:, None] + terms[1] * (sd_m**2)[:, None] + terms[2]
    tau = tau.reshape(N, sub, -1).mean(axis=1)
    return Guess(t_f, q, qd, tau)
