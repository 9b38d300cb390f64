"""A proof of infeasibility in milliseconds: start and goal in different free-space components.

Some `hera-reach` draws have no collision-free path at all: the circles wall the goal off.
The exact solver spends seconds there on starts that cannot converge; the planner asks this
module first, and a proof ends the search at once (``status: infeasible``, "proved").

For a 2-link arm the circles' configuration-space obstacles are known in closed form. Cut q1
into strips of width d. Rotating q1 by at most d/2 moves no point of the arm more than
eps = (L1 + L2) d / 2, so a pose at the strip's centre that is deeper than eps inside a circle
stays in collision across the whole strip. Per strip, link 1 is blocked (by a circle shrunk by
eps, or by the body with the matching margin), or link 2 is blocked on an exact arc of q2
around the direction to each shrunk circle. Everything not proved blocked is counted as free,
cells touching at a corner as connected, and both angles as periodic (the projection of any
path in R^2 onto the torus is a path): the free set here contains the true one, so if start
and goal are apart here, they are apart in the arm's real free space, and no trajectory
exists that the verifier could accept. The converse does not hold: "connected" proves nothing.

The body counts only through link 1 (its collisions depend on q1 alone); leaving it out for
link 2, and ignoring joint limits, only enlarges the free set, so the proof stays sound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from armtraj.arm import MOUNT_RADIUS
from armtraj.geometry import segment_point_distance
from armtraj.problem import Problem


@dataclass(frozen=True)
class CertifyConfig:
    """Resolution of the free-space map."""

    strips: int = 720  #: q1 strips over 2 pi (eps = (L1 + L2) pi / strips)
    cells: int = 360  #: q2 cells over 2 pi; a cell is blocked only if wholly inside an arc
    body_samples: int = 24  #: points along link 1 tried as witnesses of a body collision

    def __post_init__(self) -> None:
        if self.strips < 8 or self.cells < 8 or self.body_samples < 2:
            raise ValueError("CertifyConfig: strips and cells >= 8, body_samples >= 2")


def proves_disconnected(problem: Problem, cfg: CertifyConfig | None = None) -> bool:
    """True when start and goal provably lie in different components of the free space.

    False means "not proved" (also for arms other than 2-link, which this does not cover).
    """
    cfg = cfg or CertifyConfig()
    if problem.arm.n != 2:
        return False
    free = free_map(problem, cfg)
    labels, count = ndimage.label(free, structure=np.ones((3, 3), bool))
    root = _periodic_roots(labels, count)
    a, b = (labels[_cell(q, cfg)] for q in (problem.start, problem.goal))
    return bool(a and b and root[a] != root[b])


def free_map(problem: Problem, cfg: CertifyConfig) -> np.ndarray:
    """(strips, cells) boolean map over [-pi, pi)^2: False only where provably in collision."""
    L1, L2 = problem.arm.lengths
    S, G = cfg.strips, cfg.cells
    width = 2 * np.pi / S
    q1 = -np.pi + (np.arange(S) + 0.5) * width
    eps = (L1 + L2) * width / 2
    elbow = L1 * np.stack([np.cos(q1), np.sin(q1)], axis=1)  # (S, 2)
    link1_blocked = np.zeros(S, bool)
    blocked = np.zeros((S, G + 1), np.int16)  # difference array of blocked q2 cells per strip
    circles = problem.circles_array.reshape(-1, 3)
    for cx, cy, r in circles:
        radius = r - eps  # deeper than eps inside: in collision over the whole strip
        if radius <= 0:
            continue
        centre = np.array([cx, cy])
        link1_blocked |= segment_point_distance(np.zeros(2), elbow, centre) < radius
        # link 2: the arc of directions phi = q1 + q2 whose segment cuts the shrunk circle
        offset = centre - elbow
        d = np.linalg.norm(offset, axis=1)
        towards = np.arctan2(offset[:, 1], offset[:, 0])
        half = np.full(S, -1.0)  # half-width of the blocked arc; < 0: none
        inside = d <= radius
        half[inside] = 2 * np.pi
        tangent = ~inside & (d**2 - radius**2 <= L2**2)
        half[tangent] = np.arcsin(radius / d[tangent])
        reach = ~inside & ~tangent
        with np.errstate(divide="ignore", invalid="ignore"):
            cos_end = (d**2 + L2**2 - radius**2) / (2 * d * L2)
        reach &= cos_end < 1
        half[reach] = np.arccos(np.clip(cos_end[reach], -1, 1))
        _mark_arcs(blocked, towards - q1, half, G)
    if problem.body is not None:
        link1_blocked |= _link1_in_body(problem, q1, width, cfg.body_samples)
    free = np.cumsum(blocked, axis=1)[:, :G] == 0
    free[link1_blocked] = False
    return free


def _mark_arcs(blocked: np.ndarray, centre: np.ndarray, half: np.ndarray, G: int) -> None:
    """Add +1/-1 to ``blocked`` (a difference array) for the q2 cells wholly inside each
    strip's arc [centre - half, centre + half] (cells of width 2 pi / G from -pi, wrapping)."""
    width = 2 * np.pi / G
    strip = np.flatnonzero(half > 0)
    # cells first .. last - 1 lie inside (rounded inwards); shift into [0, G), split at the wrap
    first = np.ceil((centre[strip] - half[strip] + np.pi) / width + 1e-9).astype(int)
    last = np.floor((centre[strip] + half[strip] + np.pi) / width - 1e-9).astype(int)
    count = np.minimum(last - first, G)
    strip, first, count = strip[count > 0], first[count > 0], count[count > 0]
    start = first % G
    end = start + count
    wraps = end > G
    np.add.at(blocked, (strip, start), 1)
    np.add.at(blocked, (strip, np.minimum(end, G)), -1)
    np.add.at(blocked, (strip[wraps], 0), 1)
    np.add.at(blocked, (strip[wraps], end[wraps] - G), -1)


def _link1_in_body(problem: Problem, q1: np.ndarray, width: float, samples: int) -> np.ndarray:
    """Strips where some point of link 1 (past the mount) is provably below the profile over
    the whole strip: deeper than (1 + max|h'|) times how far the point can move."""
    body = problem.body
    lo, hi = body.x_range
    slope = body.max_abs_slope()
    rho = np.linspace(MOUNT_RADIUS, problem.arm.lengths[0], samples)  # (P,)
    move = rho * width / 2  # how far each point moves within the strip
    x = rho * np.cos(q1)[:, None]  # (S, P)
    y = rho * np.sin(q1)[:, None]
    within = (x >= lo + move) & (x <= hi - move)
    depth = body.height(np.clip(x, lo, hi)) - y
    return np.any(within & (depth > (1 + slope) * move), axis=1)


def _cell(q: tuple[float, ...], cfg: CertifyConfig) -> tuple[int, int]:
    wrapped = np.mod(np.asarray(q, float) + np.pi, 2 * np.pi)
    return (
        int(wrapped[0] / (2 * np.pi) * cfg.strips) % cfg.strips,
        int(wrapped[1] / (2 * np.pi) * cfg.cells) % cfg.cells,
    )


def _periodic_roots(labels: np.ndarray, count: int) -> np.ndarray:
    """Component representative of every label, with the map's opposite edges glued
    (corner neighbours across an edge included)."""
    parent = np.arange(count + 1)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    pairs = []
    for shift in (-1, 0, 1):
        pairs.append(np.stack([labels[0], np.roll(labels[-1], shift)], axis=1))
        pairs.append(np.stack([labels[:, 0], np.roll(labels[:, -1], shift)], axis=1))
    pairs = np.concatenate(pairs)
    pairs = pairs[(pairs[:, 0] > 0) & (pairs[:, 1] > 0)]
    for code in np.unique(pairs[:, 0] * (count + 1) + pairs[:, 1]):
        ra, rb = find(int(code // (count + 1))), find(int(code % (count + 1)))
        if ra != rb:
            parent[ra] = rb
    return np.array([find(i) for i in range(count + 1)])
