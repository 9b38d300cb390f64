"""Trajectories: the `armtraj.trajectory/1` JSON format."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from armtraj.problem import InputError, read_json

SCHEMA = "armtraj.trajectory/1"
STATUSES = ("ok", "infeasible", "failed")
_CORE_KEYS = {"schema", "t", "q", "qd", "tau", "status", "method", "solve_time_s", "iterations"}


@dataclass
class Trajectory:
    """Knot times t (N+1), states q, qd (N+1 x n), piecewise-constant torques tau (N x n).

    ``tau[k]`` acts on ``[t[k], t[k+1])``. ``extra`` holds any further keys (message,
    per-stage timings, verifier report, ...), written beside the core keys.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    status: str = "ok"
    method: str = "exact"
    solve_time_s: float = 0.0
    iterations: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, float).reshape(-1)
        n = np.asarray(self.q).shape[-1] if np.ndim(self.q) == 2 else 0
        rows = -1 if n else 0  # numpy cannot infer -1 rows of width 0 (a loaded failure)
        self.q = np.asarray(self.q, float).reshape(rows, n)
        self.qd = np.asarray(self.qd, float).reshape(rows, n)
        self.tau = np.asarray(self.tau, float).reshape(rows, n)

    @property
    def t_f(self) -> float:
        return float(self.t[-1]) if len(self.t) else math.nan

    @property
    def n_intervals(self) -> int:
        return len(self.tau)

    @property
    def message(self) -> str:
        return str(self.extra.get("message", ""))

    @classmethod
    def failure(cls, n: int, status: str, method: str, message: str, **kw: Any) -> Trajectory:
        """A trajectory with no samples that records why nothing usable was found."""
        empty = np.zeros((0, n))
        extra = {"message": message, **kw.pop("extra", {})}
        return cls(np.zeros(0), empty, empty, empty, status, method, extra=extra, **kw)

    def to_dict(self) -> dict:
        d = {
            "schema": SCHEMA,
            "t": self.t.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "tau": self.tau.tolist(),
            "status": self.status,
            "method": self.method,
            "solve_time_s": float(self.solve_time_s),
            "iterations": int(self.iterations),
        }
        d.update(_jsonable(self.extra))
        return d

    @classmethod
    def from_dict(cls, d: Any) -> Trajectory:
        if not isinstance(d, dict):
            raise InputError(f"trajectory: expected a JSON object, got {type(d).__name__}")
        if d.get("schema") != SCHEMA:
            raise InputError(f"schema: expected {SCHEMA!r}, got {d.get('schema')!r}")
        for key in ("t", "q", "qd", "tau", "status", "method"):
            if key not in d:
                raise InputError(f"{key}: missing")
        try:
            t = np.asarray(d["t"], float).reshape(-1)
            q, qd, tau = (np.asarray(d[k], float) for k in ("q", "qd", "tau"))
        except (TypeError, ValueError) as err:
            raise InputError(f"trajectory arrays: not numeric ({err})") from None
        if d["status"] not in STATUSES:
            raise InputError(f"status: expected one of {STATUSES}, got {d['status']!r}")
        if len(t):
            for name, arr in (("q", q), ("qd", qd), ("tau", tau)):
                if arr.ndim != 2:
                    raise InputError(f"{name}: expected a list of rows")
                if not np.all(np.isfinite(arr)):
                    raise InputError(f"{name}: must be finite")
            if q.shape != qd.shape or q.shape[0] != len(t) or tau.shape != (len(t) - 1, q.shape[1]):
                raise InputError(
                    f"shapes: t {t.shape}, q {q.shape}, qd {qd.shape}, tau {tau.shape} "
                    "(expected N+1, (N+1) x n, (N+1) x n, N x n)"
                )
            if not np.all(np.isfinite(t)) or t[0] != 0 or np.any(np.diff(t) <= 0):
                raise InputError("t: must increase strictly from 0")
        extra = {k: v for k, v in d.items() if k not in _CORE_KEYS}
        n = q.shape[1] if q.ndim == 2 else 0
        return cls(
            t=t,
            q=q.reshape(-1, n) if n else np.zeros((0, 0)),
            qd=qd.reshape(-1, n) if n else np.zeros((0, 0)),
            tau=tau.reshape(-1, n) if n else np.zeros((0, 0)),
            status=d["status"],
            method=str(d["method"]),
            solve_time_s=float(d.get("solve_time_s", 0.0)),
            iterations=int(d.get("iterations", 0)),
            extra=extra,
        )

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        return cls.from_dict(read_json(path, "trajectory"))

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict()) + "\n")


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else (1e308 if value > 0 else -1e308)
    return value


@dataclass
class Guess:
    """An initial guess on the OCP grid (knots) and, optionally, IPOPT multipliers."""

    t_f: float
    q: np.ndarray  #: (N+1) x n
    qd: np.ndarray  #: (N+1) x n
    tau: np.ndarray  #: N x n
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    nodes: np.ndarray | None = None  #: (K+1) x 2n states at every collocation node, if known
