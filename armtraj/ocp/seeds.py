"""Initial guesses for the OCP: collision-free joint-space paths on either side of obstacles.

A coarse grid over joint space is checked for collisions in one vectorised pass; Dijkstra
(under the minimum-time metric max_i |dq_i| / v_i) then finds the shortest free path, and,
for each circle, the shortest paths through a via point on either side of that circle's
obstacle region in joint space. Paths are resampled onto the OCP grid with a time guess.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from armtraj.arm import tool_velocity_np
from armtraj.geometry import circle_gaps, keeps_clearance, poses_clear
from armtraj.problem import Problem
from armtraj.trajectory import Guess


@dataclass(frozen=True)
class SeedConfig:
    """Resolution of the joint-space grid used for seeds."""

    cells_2link: int = 61  #: grid points per joint for 2 links
    cells_3link: int = 21  #: grid points per joint for 3 or more links
    margin: float = 0.8  #: how far (rad) the shoulder's grid extends beyond start and goal
    speed: float = 0.8  #: cruise speed of the guess, as a fraction of the speed limits
    ramp: float = 0.15  #: fraction of t_f spent accelerating (and braking)
    pad: float = 0.01  #: added to the t_f guess (s)


def path_guess(problem: Problem, waypoints: np.ndarray, N: int, cfg: SeedConfig) -> Guess:
    """Resample a polyline through joint space onto N intervals, with a trapezoidal timing:
    a cruise at ``cfg.speed`` of the speed limits, and of the tool-speed limit if set."""
    waypoints = np.asarray(waypoints, float)
    vmax = np.asarray(problem.arm.velocity_limit)
    seg = np.max(np.abs(np.diff(waypoints, axis=0)) / vmax, axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    waypoints = waypoints[keep]
    seg = seg[seg > 1e-9]
    if len(waypoints) < 2:
        waypoints = np.stack([waypoints[0], waypoints[0]])
        seg = np.array([0.0])
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    # Trapezoidal progress: short ramps, then a cruise at `cfg.speed` of the limits. Keeping the
    # guess well inside the speed bounds matters: IPOPT pushes a guess at its bounds inward
    # by stretching t_f, and then needs hundreds of iterations to shrink it back.
    ramp = cfg.ramp
    t_f = total / (cfg.speed * (1 - ramp)) + cfg.pad
    tau = np.linspace(0.0, 1.0, N + 1)
    rate = np.clip(np.minimum(tau, 1 - tau) / ramp, 0, 1)  # speed profile, 0 at both ends
    s = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]))])
    along = s / s[-1] * total
    q = np.stack([np.interp(along, cum, waypoints[:, i]) for i in range(waypoints.shape[1])], 1)
    t = tau * t_f
    qd = np.gradient(q, t, axis=0)
    qd[0] = qd[-1] = 0.0
    qd = np.clip(qd, -vmax, vmax)
    if problem.tool_speed_limit is not None:
        # Slower where the tool would outrun its limit at that timing (only then: a guess
        # that keeps it already is left as it was).
        peak = float(np.max(np.linalg.norm(tool_velocity_np(problem.arm, q, qd), axis=-1)))
        stretch = peak / (cfg.speed * problem.tool_speed_limit)
        if stretch > 1:
            t_f, qd = t_f * stretch, qd / stretch
    return Guess(t_f=t_f, q=q, qd=qd, tau=np.zeros((N, q.shape[1])))


class JointGrid:
    """A grid over joint space around start and goal, with free cells and a Dijkstra graph."""

    def __init__(self, problem: Problem, cfg: SeedConfig):
        n = problem.arm.n
        start, goal = np.asarray(problem.start), np.asarray(problem.goal)
        # The shoulder ranges a little beyond start and goal; the other joints over a full turn,
        # so that paths can fold around obstacles either way.
        lo = np.full(n, -np.pi + 0.05)
        hi = np.full(n, np.pi - 0.05)
        lo[0] = min(start[0], goal[0]) - cfg.margin
        hi[0] = max(start[0], goal[0]) + cfg.margin
        if problem.arm.joint_limits is not None:
            jl = np.asarray(problem.arm.joint_limits)
            lo, hi = np.maximum(lo, jl[:, 0]), np.minimum(hi, jl[:, 1])
        cells = cfg.cells_2link if n == 2 else cfg.cells_3link
        axes = [np.linspace(lo[i], hi[i], cells) for i in range(n)]
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        self.shape = mesh.shape[:-1]
        self.points = mesh.reshape(-1, n)
        self.problem = problem
        # A hair more than the clearance, so seeds keep off obstacles between grid points.
        self.free = poses_clear(
            problem.arm,
            self.points,
            problem.circles_array,
            problem.body,
            problem.clearance + 0.001,
        )
        self._graph = self._build_graph(np.asarray(problem.arm.velocity_limit))

    def _build_graph(self, vmax: np.ndarray):
        n = len(self.shape)
        index = np.arange(self.points.shape[0]).reshape(self.shape)
        rows, cols, weights = [], [], []
        for step in itertools.product((-1, 0, 1), repeat=n):
            if not any(step):
                continue
            src = index[
                tuple(
                    slice(max(0, -s), dim - max(0, s))
                    for s, dim in zip(step, self.shape, strict=True)
                )
            ]
            dst = index[
                tuple(
                    slice(max(0, s), dim - max(0, -s))
                    for s, dim in zip(step, self.shape, strict=True)
                )
            ]
            src, dst = src.ravel(), dst.ravel()
            ok = self.free[src] & self.free[dst]
            src, dst = src[ok], dst[ok]
            w = np.max(np.abs(self.points[dst] - self.points[src]) / vmax, axis=1)
            rows.append(src)
            cols.append(dst)
            weights.append(w)
        size = self.points.shape[0]
        return coo_matrix(
            (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
            shape=(size, size),
        ).tocsr()

    def nearest_free(self, q: np.ndarray) -> int | None:
        """The free grid node nearest to q (None if there is none)."""
        free = np.flatnonzero(self.free)
        if not len(free):
            return None
        d = np.max(np.abs(self.points[free] - q) / np.asarray(self.problem.arm.velocity_limit), 1)
        return int(free[np.argmin(d)])

    def shortest(self, src: int, dst: int) -> list[int] | None:
        """Node indices of the shortest free path from src to dst (None: not connected)."""
        dist, pred = dijkstra(self._graph, indices=src, return_predecessors=True)
        if not np.isfinite(dist[dst]):
            return None
        path = [dst]
        while path[-1] != src:
            path.append(int(pred[path[-1]]))
        return path[::-1]


def grid_path(problem: Problem, cfg: SeedConfig) -> np.ndarray | None:
    """The grid's shortest polyline from start to goal through cells that keep the clearance
    (None: the grid has no such way)."""
    start, goal = np.asarray(problem.start), np.asarray(problem.goal)
    grid = JointGrid(problem, cfg)
    src, dst = grid.nearest_free(start), grid.nearest_free(goal)
    cells = None if src is None or dst is None else grid.shortest(src, dst)
    return None if cells is None else np.concatenate([[start], grid.points[cells], [goal]])


def seed_paths(problem: Problem, cfg: SeedConfig, limit: int) -> list[np.ndarray]:
    """Up to ``limit`` distinct joint-space polylines from start to goal, best first."""
    return list(itertools.islice(iter_seed_paths(problem, cfg), limit))


def iter_seed_paths(problem: Problem, cfg: SeedConfig) -> Iterator[np.ndarray]:
    """`seed_paths` one at a time, each found only when asked for: the straight line where
    it keeps the clearance, the grid's shortest path, the shortest through a free point on
    either side of each circle, then fixed elbow detours. The grid is built only once a
    path after the straight line is asked for, the via points once one after the grid's
    shortest: the rescue and the planner's grid hypothesis take one path."""
    start, goal = np.asarray(problem.start), np.asarray(problem.goal)
    straight = np.stack([start, goal])
    line = start + np.linspace(0, 1, 60)[:, None] * (goal - start)
    line_free = keeps_clearance(
        problem.arm, line, problem.circles_array, problem.body, problem.clearance
    )
    paths: list[np.ndarray] = []
    if line_free:
        paths.append(straight)
        yield straight
    grid = JointGrid(problem, cfg)
    for cells in _grid_candidates(problem, grid, line_free):
        poly = np.concatenate([[start], grid.points[cells], [goal]])
        if not any(_same_path(poly, p) for p in paths):
            paths.append(poly)
            yield poly
    # Deterministic elbow detours fill the rest (also the fallback when the grid is blocked).
    mid = 0.5 * (start + goal)
    for amp in (0.6, -0.6, 1.2, -1.2, 0.3, -0.3):
        via = mid.copy()
        via[1:] += amp
        yield np.stack([start, via, goal])


def _grid_candidates(problem: Problem, grid: JointGrid, line_free: bool) -> Iterator[list[int]]:
    """The grid's cell paths from start to goal: its shortest (unless the straight line is
    free), then the shortest through each via point (`_via_points`), found lazily."""
    start, goal = np.asarray(problem.start), np.asarray(problem.goal)
    src, dst = grid.nearest_free(start), grid.nearest_free(goal)
    if src is None or dst is None:
        return
    best = grid.shortest(src, dst)
    if best is not None and not line_free:
        yield best
    for via in _via_points(problem, grid):
        a, b = grid.shortest(src, via), grid.shortest(via, dst)
        if a is not None and b is not None:
            yield a + b[1:]


def _via_points(problem: Problem, grid: JointGrid) -> list[int]:
    """For each circle, a free grid point on either side of its joint-space obstacle region."""
    vias = []
    if not len(problem.circles):
        return vias
    gaps = circle_gaps(problem.arm, grid.points, problem.circles_array).min(axis=1)  # (P, C)
    start, goal = np.asarray(problem.start), np.asarray(problem.goal)
    direction = goal - start
    normal = np.zeros_like(direction)
    if len(direction) >= 2:  # perpendicular to the start-goal line in the (q1, q2) plane
        normal[0], normal[1] = -direction[1], direction[0]
    if not np.any(normal):
        normal[1] = 1.0
    normal /= np.linalg.norm(normal)
    for j in range(gaps.shape[1]):
        hit = gaps[:, j] < problem.clearance
        if not hit.any():
            continue
        centre = grid.points[hit].mean(axis=0)
        side = (grid.points - centre) @ normal
        for sign in (1.0, -1.0):
            ok = grid.free & (sign * side > 0)
            if not ok.any():
                continue
            # The free point nearest to the region's centre on this side.
            d = np.linalg.norm(grid.points[ok] - centre, axis=1)
            vias.append(int(np.flatnonzero(ok)[np.argmin(d)]))
    return vias


def _same_path(a: np.ndarray, b: np.ndarray, tol: float = 0.15) -> bool:
    sa = _resample(a, 20)
    sb = _resample(b, 20)
    return bool(np.max(np.abs(sa - sb)) < tol)


def _resample(path: np.ndarray, k: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(seg)])
    if cum[-1] <= 0:
        return np.repeat(path[:1], k, axis=0)
    s = np.linspace(0, cum[-1], k)
    return np.stack([np.interp(s, cum, path[:, i]) for i in range(path.shape[1])], 1)
