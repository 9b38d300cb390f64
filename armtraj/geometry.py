"""Obstacle geometry: the robot's body profile and circles, with exact clearance measures.

Everything here is vectorised numpy on batches of arm poses, used by the verifier, the
samplers and the initial-guess planner. The OCP states the same conditions smoothly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from armtraj.arm import MOUNT_RADIUS, Arm, joint_positions_np

#: Eq. 8 of the paper in the shoulder frame (constant term dropped), highest power first.
HERA_PROFILE = (1e3 * 9.2620, 1e3 * 8.1510, 1e3 * 2.33488, 1e3 * 0.2018, -1e3 * 0.0059, -0.5, 0.0)
HERA_X_RANGE = (-0.35, 0.05)


@dataclass(frozen=True)
class Body:
    """A body profile y = poly(x) on x_range; the arm must stay above it there."""

    poly: tuple[float, ...]  #: polynomial coefficients, highest power first
    x_range: tuple[float, float]  #: (lo, hi) where the profile applies (m)
    name: str | None = None  #: "hera" for the preset

    def height(self, x: np.ndarray) -> np.ndarray:
        """Profile height at x (any shape)."""
        return np.polyval(np.asarray(self.poly), x)

    def max_height(self) -> float:
        """The profile's exact maximum on its x range (ends or stationary points)."""
        return float(_bin_maxima(self)[0].max())

    def max_abs_slope(self) -> float:
        """The exact maximum of |dy/dx| on the x range (ends or stationary points of y')."""
        slope = np.polyder(np.asarray(self.poly, float))
        x = [*self.x_range, *self._stationary_points(slope)]
        return float(np.max(np.abs(np.polyval(slope, np.asarray(x)))))

    def max_height_between(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """An upper bound of the profile's height on each span [x0, x1] (clipped to its x
        range; x0 <= x1): the exact maximum over the bins the span touches."""
        lo, hi = self.x_range
        table = _bin_maxima(self)
        bins = table.shape[1]
        width = (hi - lo) / bins
        # np.minimum / np.maximum and a table of floor(log2): np.clip and np.log2 were half
        # of it on the check's thousand segments
        i0 = np.minimum(np.maximum(((x0 - lo) / width).astype(int), 0), bins - 1)
        i1 = np.minimum(np.maximum(((x1 - lo) / width).astype(int), 0), bins - 1)
        level = _floor_log2(bins)[i1 - i0]
        return np.maximum(table[level, i0], table[level, i1 - (1 << level) + 1])

    def _stationary_points(self, poly: np.ndarray) -> list[float]:
        """Real zeros of poly's derivative inside the x range."""
        if len(poly) < 2:
            return []
        lo, hi = self.x_range
        roots = np.roots(np.polyder(poly))
        return [r.real for r in roots if abs(r.imag) < 1e-12 and lo <= r.real <= hi]

    def to_json(self) -> str | dict:
        """The problem file's body value ("hera" for the preset)."""
        if self.name == "hera":
            return "hera"
        return {"poly": list(self.poly), "x_range": list(self.x_range)}


#: Bins of the profile's maximum table (`Body.max_height_between`).
_PROFILE_BINS = 512


@lru_cache(maxsize=1)
def _floor_log2(bins: int) -> np.ndarray:
    """floor(log2(k + 1)) for spans of k + 1 of ``bins`` bins: the table's row that covers one."""
    return np.array([k.bit_length() - 1 for k in range(1, bins + 1)])


@lru_cache(maxsize=64)
def _bin_maxima(body: Body) -> np.ndarray:
    """Sparse table of the profile's exact bin maxima: row k holds the maximum over bins
    i .. i+2^k-1 (a bin's maximum is at its ends or at a stationary point inside). Cached by
    the body's value: every task builds its own equal `Body`, and the table costs a
    millisecond."""
    lo, hi = body.x_range
    edges = np.linspace(lo, hi, _PROFILE_BINS + 1)
    best = np.maximum(body.height(edges[:-1]), body.height(edges[1:]))
    for x in body._stationary_points(np.asarray(body.poly, float)):
        i = min(int((x - lo) / (hi - lo) * _PROFILE_BINS), _PROFILE_BINS - 1)
        best[i] = max(best[i], float(body.height(x)))
    table = [best]
    while 2 ** len(table) <= _PROFILE_BINS:
        prev, half = table[-1], 2 ** (len(table) - 1)
        table.append(np.maximum(prev, np.append(prev[half:], np.full(half, -np.inf))))
    table = np.array(table)
    table.flags.writeable = False
    return table


def hera_body() -> Body:
    """The robot top of the paper's eq. 8 in the shoulder frame."""
    return Body(poly=HERA_PROFILE, x_range=HERA_X_RANGE, name="hera")


def segment_point_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact distance from points c to segments [a, b]; broadcasting over leading axes.

    Written per coordinate: numpy's reductions over a last axis of two were two thirds of
    its time (the check's circles on 1000 poses), and the sums come out bit for bit the
    same (x then y)."""
    ax, ay, cx, cy = a[..., 0], a[..., 1], c[..., 0], c[..., 1]
    abx, aby = b[..., 0] - ax, b[..., 1] - ay
    denom = np.maximum(abx * abx + aby * aby, 1e-300)
    lam = np.clip(((cx - ax) * abx + (cy - ay) * aby) / denom, 0.0, 1.0)
    dx, dy = cx - (ax + lam * abx), cy - (ay + lam * aby)
    return np.sqrt(dx * dx + dy * dy)


def circle_gaps(arm: Arm, q: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Distance from every link to every circle minus its radius: (..., n_links, n_circles)."""
    circles = np.asarray(circles, float).reshape(-1, 3)
    p = joint_positions_np(arm, q)  # (..., n+1, 2)
    a, b = p[..., :-1, None, :], p[..., 1:, None, :]
    centres = circles[:, :2]
    return segment_point_distance(a, b, centres) - circles[:, 2]


def joint_position_jacobian(arm: Arm, q: np.ndarray) -> np.ndarray:
    """d(joint k's position)/d q_j for a batch of poses q (S, n): (S, n + 1, n, 2), the sum
    over links i in [j, k) of L_i times link i's unit normal."""
    q = np.asarray(q, float)
    S, n = q.shape
    phi = np.cumsum(q, axis=1)
    perp = np.stack([-np.sin(phi), np.cos(phi)], axis=-1) * np.asarray(arm.lengths)[:, None]
    dP = np.zeros((S, n + 1, n, 2))
    for k in range(1, n + 1):
        for j in range(k):
            dP[:, k, j] = perp[:, j:k].sum(axis=1)
    return dP


def circle_gaps_with_gradient(arm: Arm, q: np.ndarray, circles: np.ndarray):
    """Link-to-circle gaps (S, n, C) as `circle_gaps`, for a batch of poses q (S, n), and
    their gradients with respect to q (S, n, C, n)."""
    q = np.asarray(q, float)
    p = joint_positions_np(arm, q)  # (S, n+1, 2)
    dP = joint_position_jacobian(arm, q)
    a, b = p[:, :-1, None, :], p[:, 1:, None, :]  # (S, n, 1, 2)
    centre = circles[None, None, :, :2]
    ab = b - a
    lam = np.clip(np.sum((centre - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-18), 0, 1)
    closest = a + lam[..., None] * ab
    offset = closest - centre
    dist = np.linalg.norm(offset, axis=-1)
    normal = offset / np.maximum(dist, 1e-12)[..., None]  # (S, n, C, 2)
    da, db = dP[:, :-1], dP[:, 1:]  # (S, n, n_q, 2)
    dclosest = (1 - lam)[..., None, None] * da[:, :, None] + lam[..., None, None] * db[:, :, None]
    grad = np.einsum("slcd,slcjd->slcj", normal, dclosest)
    return dist - circles[None, None, :, 2], grad


def _segment_body_gap(body: Body, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact min over each segment's points with x in range of y - profile(x); +inf if none."""
    return _segment_body_minimum(body, a, b)[0]


def _segment_body_minimum(
    body: Body, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_segment_body_gap` (m,) with where it is attained: the segment parameter s in [0, 1]
    and whether s is an end of the profile's x range inside the segment (the minimiser then
    slides along the segment as it moves) rather than a segment end or a stationary point.

    Along a segment x, y are linear in s in [0, 1], so the gap is a polynomial in s and its
    minimum lies at an end of the admissible interval or at an interior local minimum
    (`_stationary_minima`).
    """
    a = a.reshape(-1, 2)
    b = b.reshape(-1, 2)
    lo, hi = body.x_range
    dx = b[:, 0] - a[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s_lo = (lo - a[:, 0]) / dx
        s_hi = (hi - a[:, 0]) / dx
    s0 = np.where(dx > 0, s_lo, s_hi)
    s1 = np.where(dx > 0, s_hi, s_lo)
    flat = np.abs(dx) < 1e-15
    inside = (a[:, 0] >= lo) & (a[:, 0] <= hi)
    empty = np.where(flat, ~inside, (s0 > 1.0) | (s1 < 0.0))
    # an end of the x range strictly inside the segment
    at_range = np.stack([~flat & (s0 > 0.0), ~flat & (s1 < 1.0)], axis=1)
    s0 = np.where(flat, 0.0, np.clip(s0, 0.0, 1.0))
    s1 = np.where(flat, 1.0, np.clip(s1, 0.0, 1.0))

    s_all = np.stack([s0, s1, *_stationary_minima(body, a, b, flat, s0, s1)], axis=1)
    # the gap at each candidate, from the profile itself (composing the profile with the
    # segment's line in s loses a few digits: 1e-12 m)
    x = a[:, :1] + s_all * dx[:, None]
    values = a[:, 1:] + s_all * (b[:, 1:] - a[:, 1:]) - np.polyval(np.asarray(body.poly, float), x)
    best = values.argmin(axis=1)  # ties go to the range's ends, listed first
    rows = np.arange(len(a))
    sliding = np.zeros(len(a), bool)
    sliding[best < 2] = at_range[rows[best < 2], best[best < 2]]
    return np.where(empty, np.inf, values[rows, best]), s_all[rows, best], sliding & ~empty


#: Points of each concave piece's table of the profile's slope (`_concave_pieces`), and the
#: safeguarded Newton steps from the table's cell: over 100,000 random segments the minima
#: agree with the roots of the composed polynomial (numpy's eigenvalues) to 3e-12 m, the
#: rounding of that composition.
_SLOPE_TABLE = 4097
_NEWTON_STEPS = 2


def _stationary_minima(
    body: Body, a: np.ndarray, b: np.ndarray, flat: np.ndarray, s0: np.ndarray, s1: np.ndarray
) -> list[np.ndarray]:
    """Per concave piece of the profile, the segment parameter of the gap's stationary
    minimum on it, where it lies in [s0, s1] (s0 elsewhere).

    Along a segment of slope k, gap(x) = a_y + k (x - a_x) - P(x): its interior minima are
    where P'(x) = k with P''(x) < 0, and on a piece where P'' < 0 the slope P' falls, so
    there is at most one. It is bracketed by a cell of the piece's table of P' and found by
    Newton's method, bisecting where a step leaves the bracket: a few vector operations per
    piece instead of the eigenvalues of a companion matrix per segment."""
    pieces = _concave_pieces(body)
    if pieces is None:
        return []
    xs, slopes, d1, d2 = pieces
    dx = b[:, 0] - a[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(flat, np.inf, (b[:, 1] - a[:, 1]) / dx)[:, None]  # (m, 1)
    has = (k <= slopes[:, 0]) & (k >= slopes[:, -1])  # (m, pieces)
    cell = np.stack([np.searchsorted(-row, -k[:, 0]) for row in slopes], axis=1)
    cell = np.clip(cell, 1, _SLOPE_TABLE - 1)
    piece = np.arange(len(xs))
    lo, hi = xs[piece, cell - 1], xs[piece, cell]
    g_lo, g_hi = slopes[piece, cell - 1] - k, slopes[piece, cell] - k
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(has, lo + (hi - lo) * g_lo / (g_lo - g_hi), lo)
        for _ in range(_NEWTON_STEPS):
            g = np.polyval(d1, x) - k
            lo, hi = np.where(g > 0, x, lo), np.where(g < 0, x, hi)
            step = x - g / np.polyval(d2, x)
            x = np.where((step >= lo) & (step <= hi), step, 0.5 * (lo + hi))
        s = (x - a[:, :1]) / dx[:, None]
    inside = has & (s >= s0[:, None]) & (s <= s1[:, None])
    return list(np.where(inside, s, s0[:, None]).T)


@lru_cache(maxsize=64)
def _concave_pieces(body: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The stretches of the profile's x range where P'' < 0, each with a table of its points
    and of P' at them, (pieces, `_SLOPE_TABLE`) each, and the coefficients of P' and P''
    (None where the profile has no such stretch: a line or convex)."""
    poly = np.asarray(body.poly, float)
    d1, d2 = np.polyder(poly), np.polyder(poly, 2)
    if len(poly) < 3 or not np.any(d2):
        return None
    lo, hi = body.x_range
    roots = np.roots(d2) if len(d2) > 1 else np.zeros(0)
    real = roots[np.abs(roots.imag) < 1e-12].real
    inner = np.sort(real[(real > lo) & (real < hi)])
    ends = np.concatenate([[lo], inner, [hi]])
    pieces = [
        np.linspace(u, v, _SLOPE_TABLE)
        for u, v in zip(ends[:-1], ends[1:], strict=True)
        if np.polyval(d2, 0.5 * (u + v)) < 0
    ]
    if not pieces:
        return None
    xs = np.stack(pieces)
    tables = xs, np.polyval(d1, xs), d1, d2
    for table in tables:
        table.flags.writeable = False
    return tables


def body_segments(arm: Arm, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The links' ends (a, b), each (..., n_links, 2), as the body sees them: link 1 starts
    at the mount's edge (its first MOUNT_RADIUS metres are exempt)."""
    p = joint_positions_np(arm, q)
    a = p[..., :-1, :].copy()
    b = p[..., 1:, :]
    direction = (b[..., 0, :] - a[..., 0, :]) / arm.lengths[0]
    a[..., 0, :] = direction * MOUNT_RADIUS
    return a, b


def body_gaps(arm: Arm, q: np.ndarray, body: Body) -> np.ndarray:
    """Exact vertical gap of every link above the body profile: (..., n_links).

    Link 1's first MOUNT_RADIUS metres (the mount) are exempt; +inf where a link has no point
    over the profile's x range.
    """
    lead = q.shape[:-1] if np.ndim(q) > 1 else ()
    a, b = body_segments(arm, q)
    gaps = _segment_body_gap(body, a, b)
    return gaps.reshape(lead + (arm.n,))


def body_gaps_with_gradient(arm: Arm, q: np.ndarray, body: Body):
    """`body_gaps` of a batch of poses q (S, n) and their gradients with respect to q
    (S, n links, n joints), exact: at the minimiser the gap's derivative along the segment
    vanishes (or the minimiser is a segment end, fixed), so the gradient is that of y -
    profile(x) at the point itself; where the minimiser is an end of the profile's x range
    inside the link, it slides along the link to stay at that x. Zero where a link has no
    point over the x range."""
    q = np.asarray(q, float)
    S, n = q.shape
    a, b = body_segments(arm, q)  # (S, n, 2)
    gaps, s, sliding = _segment_body_minimum(body, a, b)
    gaps, s, sliding = gaps.reshape(S, n), s.reshape(S, n), sliding.reshape(S, n)
    dP = joint_position_jacobian(arm, q)  # (S, n+1, n, 2)
    da, db = dP[:, :-1].copy(), dP[:, 1:]
    # link 1 starts at the mount's edge: MOUNT_RADIUS along its direction
    da[:, 0, 0] = MOUNT_RADIUS * np.stack([-np.sin(q[:, 0]), np.cos(q[:, 0])], axis=-1)
    dpoint = (1 - s)[..., None, None] * da + s[..., None, None] * db  # (S, n, n_q, 2)
    x = a[..., 0] + s * (b[..., 0] - a[..., 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        along = (b[..., 1] - a[..., 1]) / (b[..., 0] - a[..., 0])
    slope = np.where(sliding, along, np.polyval(np.polyder(np.asarray(body.poly, float)), x))
    grad = dpoint[..., 1] - slope[..., None] * dpoint[..., 0]
    return gaps, np.where(np.isfinite(gaps)[..., None], grad, 0.0)


def pose_clearance(arm: Arm, q: np.ndarray, circles: np.ndarray, body: Body | None) -> np.ndarray:
    """Smallest gap of a batch of poses to any circle or the body: (...,). +inf if no obstacle."""
    q = np.asarray(q, float)
    gaps = np.full(q.shape[:-1], np.inf)
    if len(np.asarray(circles).reshape(-1, 3)):
        gaps = np.minimum(gaps, circle_gaps(arm, q, circles).min(axis=(-1, -2)))
    if body is not None:
        gaps = np.minimum(gaps, body_gaps(arm, q, body).min(axis=-1))
    return gaps


def poses_clear(
    arm: Arm, q: np.ndarray, circles: np.ndarray, body: Body | None, clearance: float
) -> np.ndarray:
    """Which poses of the batch q (..., n) clear every circle and the body by ``clearance``:
    ``pose_clearance(...) >= clearance``, with the body's exact gaps computed only for the
    poses that a cheap lower bound (a link's lower end minus the profile's maximum under it,
    `Body.max_height_between`) does not already prove clear, that clear the circles, and
    that no point along a link proves short of it (`_clears_body`)."""
    q = np.asarray(q, float)
    lead = q.shape[:-1]
    q = q.reshape(-1, arm.n)
    circles = np.asarray(circles, float).reshape(-1, 3)
    clear = np.ones(len(q), bool)
    if len(circles):
        clear = circle_gaps(arm, q, circles).min(axis=(-1, -2)) >= clearance
    if body is not None and clear.any():
        clear[clear] = _clears_body(arm, q[clear], body, clearance)
    return clear.reshape(lead)


def keeps_clearance(
    arm: Arm, q: np.ndarray, circles: np.ndarray, body: Body | None, clearance: float
) -> bool:
    """Whether every pose of the batch clears every circle and the body by ``clearance``
    (`poses_clear` of them all, stopping at the circles where one does not)."""
    q = np.asarray(q, float).reshape(-1, arm.n)
    circles = np.asarray(circles, float).reshape(-1, 3)
    if len(circles) and circle_gaps(arm, q, circles).min() < clearance:
        return False
    if body is None:
        return True
    return bool(body_gaps_below(arm, q, body, clearance).min() >= clearance)


#: Points along each link at which `_clears_body` looks for a gap below the level.
SHORT_SAMPLES = 5


def _clears_body(arm: Arm, q: np.ndarray, body: Body, level: float) -> np.ndarray:
    """Whether each pose of the batch q (S, n) clears the body by ``level``: the exact gaps
    (a root search per link) only where neither a lower bound proves it clear
    (`body_gap_bounds`) nor the gap at one of `SHORT_SAMPLES` points along a link proves it
    short. On a joint-space grid most poses near the body dip into it (6459 of the 7465
    that the bound leaves open, over 20 hera-reach grids), and a point below the level says
    so without the search. (Not for a path that is to be proved clear, `keeps_clearance`:
    there every open pose needs its search anyway, and the samples would only add to it.)"""
    clear = np.all(body_gap_bounds(arm, q, body) >= level, axis=-1)
    open_ = np.flatnonzero(~clear)
    if not len(open_):
        return clear
    a, b = body_segments(arm, q[open_])  # (m, n, 2)
    s = np.linspace(0.0, 1.0, SHORT_SAMPLES)[:, None]
    points = a[..., None, :] + s * (b - a)[..., None, :]  # (m, n, K, 2)
    x, y = points[..., 0], points[..., 1]
    lo, hi = body.x_range
    over = (x >= lo) & (x <= hi)
    # a nanometre below: where the sampled gap meets the level, the rounding of another
    # evaluation of the profile must not decide; the exact search does
    short = np.any(over & (y - body.height(x) < level - 1e-9), axis=(-1, -2))
    exact = open_[~short]
    if len(exact):
        clear[exact] = body_gaps(arm, q[exact], body).min(axis=-1) >= level
    return clear


def body_gap_bounds(arm: Arm, q: np.ndarray, body: Body) -> np.ndarray:
    """A cheap lower bound of `body_gaps` (..., n_links): each link's lower end minus the
    profile's maximum under it (`Body.max_height_between`); +inf where a link has no point
    over the profile's x range."""
    a, b = body_segments(arm, q)
    x0, x1 = np.minimum(a[..., 0], b[..., 0]), np.maximum(a[..., 0], b[..., 0])
    lo, hi = body.x_range
    bound = np.minimum(a[..., 1], b[..., 1]) - body.max_height_between(x0, x1)
    return np.where((x1 >= lo) & (x0 <= hi), bound, np.inf)


def body_gaps_below(arm: Arm, q: np.ndarray, body: Body, level: float | np.ndarray) -> np.ndarray:
    """`body_gaps` of a batch of poses q (S, n) wherever the gap may be below ``level``
    (one number, or one per link), and elsewhere a lower bound at or above it: exact where it
    matters, the exact root search only for poses near the body."""
    gaps = body_gap_bounds(arm, q, body)
    near = np.any(gaps < level, axis=-1)
    if near.any():
        gaps[near] = body_gaps(arm, q[near], body)
    return gaps


def body_edge_gaps(arm: Arm, q: np.ndarray, body: Body, margin: np.ndarray) -> np.ndarray:
    """The body profile continued flat for ``margin`` metres past each end of its x range:
    min of y - profile(end) over every link's points with x in [lo - margin, lo] or
    [hi, hi + margin], per link: (..., n_links); +inf where a link has no such point.

    ``margin`` broadcasts against (..., n_links). With `body_gaps` this bounds the gap of
    a pose that is within ``margin`` of this one (the verifier's proof between samples):
    a link point that moves into the x range must come from within the margin outside it.
    Link 1's mount is exempt as in `body_gaps`.
    """
    a, b = body_segments(arm, q)
    margin = np.broadcast_to(np.asarray(margin, float), a.shape[:-1])
    lo, hi = body.x_range
    level_lo, level_hi = (float(v) for v in body.height(np.array([lo, hi])))
    left = segment_line_gap(a, b, lo - margin, np.full_like(margin, lo), (lo, level_lo, 0.0))
    right = segment_line_gap(a, b, np.full_like(margin, hi), hi + margin, (hi, level_hi, 0.0))
    return np.minimum(left, right)


def segment_line_gap(
    a: np.ndarray, b: np.ndarray, x0: np.ndarray, x1: np.ndarray, line: tuple[float, float, float]
) -> np.ndarray:
    """Min of y - line(x) over the points of segments [a, b] with x in [x0, x1] (elementwise
    over the leading axes), for the line through (xe, ye) of slope k, ``line = (xe, ye, k)``;
    +inf where the segment has no such point. The difference is linear along a segment, so
    the minimum is at an end of the admissible part."""
    xe, ye, k = line
    ax, ay = a[..., 0], a[..., 1]
    dx, dy = b[..., 0] - ax, b[..., 1] - ay
    flat = np.abs(dx) < 1e-15
    with np.errstate(divide="ignore", invalid="ignore"):
        s_a = (x0 - ax) / dx
        s_b = (x1 - ax) / dx
    s0 = np.where(flat, 0.0, np.clip(np.minimum(s_a, s_b), 0.0, 1.0))
    s1 = np.where(flat, 1.0, np.clip(np.maximum(s_a, s_b), 0.0, 1.0))
    empty = np.where(
        flat,
        (ax < x0) | (ax > x1),
        (np.maximum(s_a, s_b) < 0.0) | (np.minimum(s_a, s_b) > 1.0) | (x1 < x0),
    )

    def gap(s):
        return ay + s * dy - ye - k * (ax + s * dx - xe)

    return np.where(empty, np.inf, np.minimum(gap(s0), gap(s1)))
