"""Planning problems: the `armtraj.problem/1` JSON format, parsed and validated."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from armtraj.arm import Arm, preset
from armtraj.errors import InputError
from armtraj.geometry import Body, hera_body, pose_clearance
from armtraj.io import read_json, write_json

SCHEMA = "armtraj.problem/1"
_KEYS = {"schema", "arm", "start", "goal", "circles", "body", "clearance", "tool_speed_limit"}
_ARM_KEYS = {
    "lengths",
    "com",
    "inertia",
    "mass",
    "torque_limit",
    "velocity_limit",
    "gravity",
    "joint_limits",
}
_ARM_REQUIRED = _ARM_KEYS - {"gravity", "joint_limits"}


def _number(value: Any, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{name}: must be finite, got {value}")
    if positive and value <= 0:
        raise InputError(f"{name}: must be positive, got {value}")
    if nonneg and value < 0:
        raise InputError(f"{name}: must not be negative, got {value}")
    return value


def _vector(value: Any, name: str, n: int | None = None, **checks: bool) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise InputError(f"{name}: expected a list of numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise InputError(f"{name}: expected {n} values, got {len(value)}")
    return tuple(_number(v, f"{name}[{i}]", **checks) for i, v in enumerate(value))


def parse_arm(value: Any) -> Arm:
    """The arm field: a preset name or an object of link parameters and limits."""
    if isinstance(value, str):
        try:
            return preset(value)
        except KeyError as err:
            raise InputError(f"arm: {err.args[0]}") from None
    if not isinstance(value, dict):
        raise InputError(f"arm: expected a preset name or an object, got {value!r}")
    unknown = set(value) - _ARM_KEYS
    if unknown:
        raise InputError(f"arm: unknown keys {sorted(unknown)}")
    missing = _ARM_REQUIRED - set(value)
    if missing:
        raise InputError(f"arm: missing keys {sorted(missing)}")
    lengths = _vector(value["lengths"], "arm.lengths", positive=True)
    n = len(lengths)
    if n < 2:
        raise InputError(f"arm.lengths: an arm needs at least 2 links, got {n}")
    joint_limits = None
    if value.get("joint_limits") is not None:
        raw = value["joint_limits"]
        if not isinstance(raw, (list, tuple)) or len(raw) != n:
            raise InputError(f"arm.joint_limits: expected {n} [lo, hi] pairs")
        joint_limits = tuple(_vector(p, f"arm.joint_limits[{i}]", 2) for i, p in enumerate(raw))
        for i, (lo, hi) in enumerate(joint_limits):
            if lo >= hi:
                raise InputError(f"arm.joint_limits[{i}]: lo must be below hi, got {lo}, {hi}")
    return Arm(
        lengths=lengths,
        com=_vector(value["com"], "arm.com", n, nonneg=True),
        inertia=_vector(value["inertia"], "arm.inertia", n, positive=True),
        mass=_vector(value["mass"], "arm.mass", n, positive=True),
        torque_limit=_vector(value["torque_limit"], "arm.torque_limit", n, positive=True),
        velocity_limit=_vector(value["velocity_limit"], "arm.velocity_limit", n, positive=True),
        gravity=_number(value.get("gravity", 0.0), "arm.gravity", nonneg=True),
        joint_limits=joint_limits,
    )


def parse_body(value: Any) -> Body | None:
    """The body field: "hera", null or a polynomial profile over an x range."""
    if value is None:
        return None
    if value == "hera":
        return hera_body()
    if not isinstance(value, dict):
        raise InputError(f'body: expected "hera", null or an object, got {value!r}')
    unknown = set(value) - {"poly", "x_range"}
    if unknown:
        raise InputError(f"body: unknown keys {sorted(unknown)}")
    for key in ("poly", "x_range"):
        if key not in value:
            raise InputError(f"body: missing key {key!r}")
    poly = _vector(value["poly"], "body.poly")
    if not poly:
        raise InputError("body.poly: needs at least one coefficient")
    lo, hi = _vector(value["x_range"], "body.x_range", 2)
    if lo >= hi:
        raise InputError(f"body.x_range: lo must be below hi, got {lo}, {hi}")
    return Body(poly=poly, x_range=(lo, hi))


@dataclass(frozen=True)
class Problem:
    """One rest-to-rest minimum-time planning task (see DESIGN.md, `armtraj.problem/1`)."""

    arm: Arm
    start: tuple[float, ...]
    goal: tuple[float, ...]
    circles: tuple[tuple[float, float, float], ...] = ()
    body: Body | None = field(default_factory=hera_body)
    clearance: float = 0.005
    tool_speed_limit: float | None = None

    def __post_init__(self) -> None:
        self.validate()

    @classmethod
    def from_dict(cls, d: Any) -> Problem:
        """Parse and validate a problem object (an InputError names the field)."""
        if not isinstance(d, dict):
            raise InputError(f"problem: expected a JSON object, got {type(d).__name__}")
        if d.get("schema") != SCHEMA:
            raise InputError(f"schema: expected {SCHEMA!r}, got {d.get('schema')!r}")
        unknown = set(d) - _KEYS
        if unknown:
            raise InputError(f"problem: unknown keys {sorted(unknown)}")
        for key in ("arm", "start", "goal"):
            if key not in d:
                raise InputError(f"{key}: missing")
        arm = parse_arm(d["arm"])
        raw_circles = d.get("circles", [])
        if not isinstance(raw_circles, (list, tuple)):
            raise InputError(f"circles: expected a list of [x, y, r], got {raw_circles!r}")
        circles = tuple(_vector(c, f"circles[{i}]", 3) for i, c in enumerate(raw_circles))
        tool = d.get("tool_speed_limit")
        return cls(
            arm=arm,
            start=_vector(d["start"], "start", arm.n),
            goal=_vector(d["goal"], "goal", arm.n),
            circles=circles,
            body=parse_body(d.get("body", "hera")),
            clearance=_number(d.get("clearance", 0.005), "clearance", nonneg=True),
            tool_speed_limit=None
            if tool is None
            else _number(tool, "tool_speed_limit", positive=True),
        )

    @classmethod
    def load(cls, path: str | Path) -> Problem:
        """Read and validate a problem file."""
        return cls.from_dict(read_json(path, "problem"))

    def to_dict(self) -> dict:
        """The armtraj.problem/1 JSON object."""
        return {
            "schema": SCHEMA,
            "arm": self.arm.name if self.arm.name else self.arm.to_dict(),
            "start": list(self.start),
            "goal": list(self.goal),
            "circles": [list(c) for c in self.circles],
            "body": None if self.body is None else self.body.to_json(),
            "clearance": self.clearance,
            "tool_speed_limit": self.tool_speed_limit,
        }

    def save(self, path: str | Path) -> None:
        """Write the problem file."""
        write_json(path, self.to_dict())

    @property
    def circles_array(self) -> np.ndarray:
        """The circles as an array (C, 3) of x, y, r."""
        return np.asarray(self.circles, float).reshape(-1, 3)

    def validate(self) -> None:
        """Checks that hold however the problem was made; raises InputError naming the field."""
        n = self.arm.n
        for name in ("start", "goal"):
            value = getattr(self, name)
            if len(value) != n:
                raise InputError(f"{name}: expected {n} values, got {len(value)}")
            if not all(math.isfinite(v) for v in value):
                raise InputError(f"{name}: must be finite")
        for i, (x, y, r) in enumerate(self.circles):
            if not all(math.isfinite(v) for v in (x, y, r)):
                raise InputError(f"circles[{i}]: must be finite")
            if r <= 0:
                raise InputError(f"circles[{i}]: radius must be positive, got {r}")
        if self.arm.joint_limits is not None:
            for name in ("start", "goal"):
                for i, (v, (lo, hi)) in enumerate(
                    zip(getattr(self, name), self.arm.joint_limits, strict=True)
                ):
                    if not lo <= v <= hi:
                        raise InputError(
                            f"{name}[{i}]: {v} is outside arm.joint_limits[{i}] [{lo}, {hi}]"
                        )
        for name in ("start", "goal"):
            gap = float(
                pose_clearance(
                    self.arm, np.asarray(getattr(self, name)), self.circles_array, self.body
                )
            )
            if gap < 0:
                raise InputError(f"{name}: pose is in collision (penetration {-gap:.4f} m)")
