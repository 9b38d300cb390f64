"""Trajectories: the `armtraj.trajectory/1` JSON format, and guesses on the OCP grid."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from armtraj.errors import InputError
from armtraj.io import jsonable, read_json, write_json

if TYPE_CHECKING:
    from armtraj.planner.result import PlanRecord

SCHEMA = "armtraj.trajectory/1"
STATUSES = ("ok", "infeasible", "failed")
#: The keys a trajectory file must have; everything else is metadata.
REQUIRED_KEYS = ("t", "q", "qd", "tau")
_CORE_KEYS = {"schema", *REQUIRED_KEYS, "status", "method", "solve_time_s", "iterations", "message"}


def _frozen_array(value: Any, rows: int, n: int) -> np.ndarray:
    arr = np.array(value, float).reshape(rows, n)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True)
class Trajectory:
    """Knot times t (N+1), states q, qd (N+1 x n), piecewise-constant torques tau (N x n).

    ``tau[k]`` acts on ``[t[k], t[k+1])``. Immutable once made: the arrays are read-only and
    changes make a new trajectory (``dataclasses.replace``, `with_extra`). ``message`` says
    why a status was given; ``extra`` holds further metadata (the verifier's report, a loaded
    file's unknown keys, ...), written beside the core keys; ``plan`` is the planner's record
    of how it found this trajectory (`armtraj.planner.result.PlanRecord`), None otherwise.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    status: str = "ok"
    method: str = "exact"
    solve_time_s: float = 0.0
    iterations: int = 0
    message: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    plan: PlanRecord | None = None

    def __post_init__(self) -> None:
        t = np.array(self.t, float).reshape(-1)
        t.flags.writeable = False
        n = np.asarray(self.q).shape[-1] if np.ndim(self.q) == 2 else 0
        rows = -1 if n else 0  # numpy cannot infer -1 rows of width 0 (a loaded failure)
        set_ = object.__setattr__
        set_(self, "t", t)
        for name in ("q", "qd", "tau"):
            set_(self, name, _frozen_array(getattr(self, name), rows, n))
        set_(self, "extra", MappingProxyType(dict(self.extra)))

    @property
    def t_f(self) -> float:
        """The final time (NaN for a trajectory with no samples)."""
        return float(self.t[-1]) if len(self.t) else math.nan

    @property
    def n_intervals(self) -> int:
        """N, the number of constant-torque intervals."""
        return len(self.tau)

    def with_extra(self, **items: Any) -> Trajectory:
        """A copy with ``items`` added to ``extra``."""
        return replace(self, extra={**self.extra, **items})

    @classmethod
    def failure(cls, n: int, status: str, method: str, message: str, **kw: Any) -> Trajectory:
        """A trajectory with no samples that records why nothing usable was found."""
        empty = np.zeros((0, n))
        return cls(np.zeros(0), empty, empty, empty, status, method, message=message, **kw)

    def to_dict(self) -> dict:
        """The `armtraj.trajectory/1` JSON object."""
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
        if self.message:
            d["message"] = self.message
        d.update(jsonable(dict(self.extra)))
        if self.plan is not None:
            d.update(self.plan.to_dict())
        return d

    @classmethod
    def from_dict(cls, d: Any) -> Trajectory:
        """Parse a trajectory object: only ``t``, ``q``, ``qd``, ``tau`` are required (a file
        from another tool verifies); ``status`` defaults to ``ok``, ``method`` to ``unknown``."""
        if not isinstance(d, dict):
            raise InputError(f"trajectory: expected a JSON object, got {type(d).__name__}")
        if "schema" in d and d["schema"] != SCHEMA:
            raise InputError(f"schema: expected {SCHEMA!r}, got {d.get('schema')!r}")
        missing = [k for k in REQUIRED_KEYS if k not in d]
        if missing:
            raise InputError(f"trajectory: missing {', '.join(missing)}")
        try:
            t = np.asarray(d["t"], float).reshape(-1)
            q, qd, tau = (np.asarray(d[k], float) for k in ("q", "qd", "tau"))
        except (TypeError, ValueError) as err:
            raise InputError(f"trajectory arrays: not numeric ({err})") from None
        status = d.get("status", "ok")
        if status not in STATUSES:
            raise InputError(f"status: expected one of {STATUSES}, got {status!r}")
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
        n = q.shape[1] if q.ndim == 2 else 0
        try:
            solve_time_s = float(d.get("solve_time_s", 0.0))
            iterations = int(d.get("iterations", 0))
        except (TypeError, ValueError) as err:
            raise InputError(f"solve_time_s / iterations: not a number ({err})") from None
        return cls(
            t=t,
            q=q.reshape(-1, n) if n else np.zeros((0, 0)),
            qd=qd.reshape(-1, n) if n else np.zeros((0, 0)),
            tau=tau.reshape(-1, n) if n else np.zeros((0, 0)),
            status=status,
            method=str(d.get("method", "unknown")),
            solve_time_s=solve_time_s,
            iterations=iterations,
            message=str(d.get("message", "")),
            extra={k: v for k, v in d.items() if k not in _CORE_KEYS},
        )

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a trajectory file (an `InputError` names what is missing or malformed)."""
        return cls.from_dict(read_json(path, "trajectory"))

    def save(self, path: str | Path) -> None:
        """Write the trajectory file (its folder is created)."""
        write_json(path, self.to_dict(), indent=None)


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
