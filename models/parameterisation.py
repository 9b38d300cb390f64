"""What the network predicts: trajectory parameterisations and their encode/decode maps.

Two candidates, compared in ``bench/bench_parameterisation.py``:

- ``knots``: log t_f, and on the solver's own grid the deviation of q from the straight line,
  qd / v_max and the scaled torques u = tau / tau_max. Large (about 300 numbers for 2 links)
  but it starts the refinement at the optimum's own structure (bang-bang torques included).
- ``spline``: log t_f and K clamped cubic B-spline coefficients per joint for the deviation of
  q from the straight line; qd from the spline's derivative, torques from inverse dynamics.
  Compact (1 + K n numbers), but it smooths the torque switches the refinement must rebuild.

Both decode to an ``armtraj.ocp.Guess`` on the OCP grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

from armtraj.trajectory import Guess


@dataclass(frozen=True)
class Parameterisation:
    """Maps between trajectories on the OCP grid (N intervals, n joints) and flat vectors."""

    kind: str  #: "knots" or "spline"
    N: int  #: OCP intervals
    n: int  #: joints
    spline_coeffs: int = 8  #: B-spline coefficients per joint (spline only)

    def __post_init__(self) -> None:
        if self.kind not in ("knots", "spline"):
            raise ValueError(f"Parameterisation.kind: 'knots' or 'spline', got {self.kind!r}")

    @property
    def size(self) -> int:
        """Length of one flat vector."""
        if self.kind == "knots":
            return 1 + 2 * (self.N - 1) * self.n + self.N * self.n
        return 1 + self.spline_coeffs * self.n

    def _line(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Straight line start->goal at the knots: (..., N+1, n)."""
        s = np.linspace(0.0, 1.0, self.N + 1)[:, None]
        return start[..., None, :] + s * (goal - start)[..., None, :]

    def _basis(self) -> np.ndarray:
        """Spline basis at the knots with both end coefficients pinned to zero: (N+1, K)."""
        K, degree = self.spline_coeffs + 2, 3
        inner = np.linspace(0, 1, K - degree + 1)
        t = np.concatenate([[0.0] * degree, inner, [1.0] * degree])
        s = np.linspace(0.0, 1.0, self.N + 1)
        full = BSpline.design_matrix(s, t, degree).toarray()
        return full[:, 1:-1]  # zero deviation at start and goal

    def encode(self, start, goal, t_f, q, qd, tau, vmax, tau_max) -> np.ndarray:
        """Flat vectors (B, size) from batched trajectories on the grid."""
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        dev = np.asarray(q) - self._line(start, goal)
        log_tf = np.log(np.asarray(t_f, float))[:, None]
        B = len(log_tf)
        if self.kind == "knots":
            return np.concatenate(
                [
                    log_tf,
                    dev[:, 1:-1].reshape(B, -1),
                    (np.asarray(qd)[:, 1:-1] / vmax).reshape(B, -1),
                    (np.asarray(tau) / tau_max).reshape(B, -1),
                ],
                axis=1,
            )
        basis = self._basis()
        coeffs, *_ = np.linalg.lstsq(
            basis, dev.transpose(1, 0, 2).reshape(self.N + 1, -1), rcond=None
        )
        coeffs = coeffs.reshape(self.spline_coeffs, B, self.n).transpose(1, 0, 2)
        return np.concatenate([log_tf, coeffs.reshape(B, -1)], axis=1)

    def decode(self, y: np.ndarray, start, goal, vmax, tau_max, model=None) -> Guess:
        """A Guess for one task from one predicted vector."""
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        N, n = self.N, self.n
        t_f = float(np.exp(np.clip(y[0], -5.0, 3.0)))
        line = self._line(start, goal)
        if self.kind == "knots":
            m = (N - 1) * n
            dev = np.zeros((N + 1, n))
            dev[1:-1] = y[1 : 1 + m].reshape(N - 1, n)
            qd = np.zeros((N + 1, n))
            qd[1:-1] = y[1 + m : 1 + 2 * m].reshape(N - 1, n) * vmax
            u = np.clip(y[1 + 2 * m :].reshape(N, n), -1.0, 1.0)
            return Guess(t_f, line + dev, np.clip(qd, -vmax, vmax), u * tau_max)
        basis = self._basis()
        dev = basis @ y[1:].reshape(self.spline_coeffs, n)
        q = line + dev
        t = np.linspace(0.0, t_f, N + 1)
        qd = np.gradient(q, t, axis=0)
        qd[0] = qd[-1] = 0.0
        tau = np.zeros((N, n))
        if model is not None:  # inverse dynamics at interval midpoints
            qdd = np.diff(qd, axis=0) / np.diff(t)[:, None]
            qm, qdm = 0.5 * (q[1:] + q[:-1]), 0.5 * (qd[1:] + qd[:-1])
            for k in range(N):
                tau[k] = np.asarray(model.inverse_dynamics(qm[k], qdm[k], qdd[k])).ravel()
        return Guess(t_f, q, np.clip(qd, -vmax, vmax), np.clip(tau, -tau_max, tau_max))
