"""Task distributions (DESIGN.md): `hera-reach`, `hera-anystart` and custom ones from a file.

Every draw is reproducible from (distribution, seed, index): draw ``index`` of ``seed`` uses
its own generator seeded with ``SeedSequence([seed, index])``, so shards, workers and resumed
jobs all see the same tasks in any order.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from armtraj.arm import REST_POSES
from armtraj.errors import InputError
from armtraj.geometry import circle_gaps, pose_clearance
from armtraj.io import jsonable
from armtraj.problem import Problem, _number, _vector, parse_arm, parse_body

#: Redraws of one circle before it is dropped (DESIGN.md).
CIRCLE_TRIES = 100
#: Redraws of a start or goal before the distribution is declared unsatisfiable.
POSE_TRIES = 10_000


@dataclass(frozen=True)
class TaskDistribution:
    """A distribution over planning tasks. Ranges are [lo, hi] with uniform draws."""

    name: str
    arm: str | dict = "hera"  #: preset name or inline arm object (as in problem files)
    start: tuple[float, ...] | None = (2.356, 0.0)  #: fixed start; None draws it like the goal
    goal_ranges: tuple[tuple[float, float], ...] = ((0.3, 2.8), (-1.5, 1.5))  #: per joint
    circle_count: tuple[int, int] = (0, 3)  #: inclusive range, uniform over integers
    circle_rho: tuple[float, float] = (0.08, 0.30)  #: centre distance from the shoulder (m)
    circle_angle: tuple[float, float] = (0.0, math.pi)  #: centre angle from +x (rad)
    circle_radius: tuple[float, float] = (0.015, 0.04)  #: (m)
    body: str | dict | None = "hera"
    clearance: float = 0.005
    min_move: float = 0.2  #: goals with max |goal - start| below this are redrawn (rad)
    circle_margin: float = 0.005  #: circles within clearance + this of start/goal are redrawn
    tool_speed_limit: float | None = None
    _arm_cache: Any = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        arm = parse_arm(self.arm)
        object.__setattr__(self, "_arm_cache", arm)
        parse_body(self.body)
        n = arm.n
        if len(self.goal_ranges) != n:
            got = len(self.goal_ranges)
            raise InputError(f"goal_ranges: expected {n} [lo, hi] ranges, got {got}")
        if self.start is not None and len(self.start) != n:
            raise InputError(f"start: expected {n} values, got {len(self.start)}")
        for name in ("circle_rho", "circle_angle", "circle_radius", "circle_count"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise InputError(f"{name}: expected finite [lo, hi] with lo <= hi, got {[lo, hi]}")
        for i, (lo, hi) in enumerate(self.goal_ranges):
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise InputError(f"goal_ranges[{i}]: expected finite [lo, hi], got {[lo, hi]}")
        if self.circle_count[0] < 0 or self.circle_radius[0] <= 0:
            raise InputError("circle_count and circle_radius: must be positive")
        if self.clearance < 0 or self.min_move < 0:
            raise InputError("clearance and min_move: must not be negative")

    def to_dict(self) -> dict:
        """The distribution as JSON values (tuples as lists): what a distribution file holds."""
        d = asdict(self)
        d.pop("_arm_cache")
        return jsonable(d)

    @classmethod
    def from_dict(cls, d: dict) -> TaskDistribution:
        """A distribution from a file's mapping; every field is checked like a problem file's."""
        if not isinstance(d, dict):
            raise InputError("distribution: expected a mapping")
        known = {f for f in cls.__dataclass_fields__ if not f.startswith("_")}
        unknown = set(d) - known
        if unknown:
            raise InputError(f"distribution: unknown keys {sorted(unknown)}")
        d = dict(d)
        if "goal_ranges" in d:
            ranges = d["goal_ranges"]
            if not isinstance(ranges, (list, tuple)):
                raise InputError(f"goal_ranges: expected a list of [lo, hi], got {ranges!r}")
            d["goal_ranges"] = tuple(_pair(r, f"goal_ranges[{i}]") for i, r in enumerate(ranges))
        for key in ("circle_count", "circle_rho", "circle_angle", "circle_radius"):
            if key in d:
                d[key] = _pair(d[key], key)
        if "circle_count" in d and not all(float(v).is_integer() for v in d["circle_count"]):
            raise InputError(f"circle_count: expected integers, got {list(d['circle_count'])}")
        if "circle_count" in d:
            d["circle_count"] = tuple(int(v) for v in d["circle_count"])
        if d.get("start") is not None:
            d["start"] = _vector(d["start"], "start")
        for key in ("clearance", "min_move", "circle_margin"):
            if key in d:
                d[key] = _number(d[key], key, nonneg=True)
        if d.get("tool_speed_limit") is not None:
            d["tool_speed_limit"] = _number(
                d["tool_speed_limit"], "tool_speed_limit", positive=True
            )
        if "name" in d and not isinstance(d["name"], str):
            raise InputError(f"name: expected a string, got {d['name']!r}")
        try:
            return cls(**d)
        except TypeError as err:
            raise InputError(f"distribution: {err}") from None

    def sample(self, seed: int, index: int) -> Problem:
        """Draw task ``index`` of ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
        arm = self._arm_cache
        body = parse_body(self.body)
        empty = np.zeros((0, 3))

        def draw_pose() -> np.ndarray:
            lo, hi = np.asarray(self.goal_ranges).T
            return rng.uniform(lo, hi)

        def pose_ok(q: np.ndarray) -> bool:
            return float(pose_clearance(arm, q, empty, body)) >= self.clearance

        start = np.asarray(self.start, float) if self.start is not None else None
        for _ in range(POSE_TRIES):
            if self.start is None:
                start = draw_pose()
                if not pose_ok(start):
                    continue
            goal = draw_pose()
            if pose_ok(goal) and np.max(np.abs(goal - start)) >= self.min_move:
                break
        else:
            raise InputError(f"distribution {self.name}: no valid start/goal in {POSE_TRIES} draws")

        circles = []
        count = int(rng.integers(self.circle_count[0], self.circle_count[1] + 1))
        poses = np.stack([start, goal])
        for _ in range(count):
            for _ in range(CIRCLE_TRIES):
                rho = rng.uniform(*self.circle_rho)
                angle = rng.uniform(*self.circle_angle)
                radius = rng.uniform(*self.circle_radius)
                c = np.array([[rho * math.cos(angle), rho * math.sin(angle), radius]])
                if circle_gaps(arm, poses, c).min() >= self.clearance + self.circle_margin:
                    circles.append(tuple(float(v) for v in c[0]))
                    break
        return Problem(
            arm=arm,
            start=tuple(float(v) for v in start),
            goal=tuple(float(v) for v in goal),
            circles=tuple(circles),
            body=body,
            clearance=self.clearance,
            tool_speed_limit=self.tool_speed_limit,
        )

    def samples(self, seed: int, n: int, offset: int = 0) -> list[Problem]:
        """Draws ``offset .. offset + n - 1`` of ``seed``."""
        return [self.sample(seed, offset + i) for i in range(n)]


def _pair(value: Any, name: str) -> tuple[float, float]:
    """A [lo, hi] range of two finite numbers, checked like a problem file's fields."""
    lo, hi = _vector(value, name, 2)
    return lo, hi


def hera_reach() -> TaskDistribution:
    """`hera-reach` (DESIGN.md): the HERA preset from its rest pose to random goals, 0-3 circles."""
    return TaskDistribution(name="hera-reach", start=REST_POSES["hera"])


def hera_anystart() -> TaskDistribution:
    """`hera-anystart`: `hera-reach` with the start drawn like the goal."""
    return TaskDistribution(name="hera-anystart", start=None)


#: The built-in distributions by name.
BUILTIN = {"hera-reach": hera_reach, "hera-anystart": hera_anystart}


def get_distribution(name_or_path: str | Path) -> TaskDistribution:
    """A built-in distribution by name, or a custom one from a YAML or JSON file."""
    key = str(name_or_path)
    if key in BUILTIN:
        return BUILTIN[key]()
    path = Path(key)
    if not path.exists():
        raise InputError(
            f"distribution: {key!r} is neither a built-in ({sorted(BUILTIN)}) nor a file"
        )
    text = path.read_text()
    try:
        data = yaml.safe_load(text) if path.suffix in (".yaml", ".yml") else json.loads(text)
    except Exception as err:  # noqa: BLE001 - any parse error is bad input
        raise InputError(f"distribution file {path}: cannot parse ({err})") from None
    if isinstance(data, dict):
        data.setdefault("name", path.stem)
    return TaskDistribution.from_dict(data)
