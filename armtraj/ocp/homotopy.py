"""Homotopy signatures of arm trajectories: which local optimum (mode) a trajectory is.

Two locally optimal trajectories of the same task can pass the same circle on different sides
(a link sweeps above it or below it), or pass no circle at all and still differ (elbow up
versus elbow down). A *mode* is told apart by two things:

- the **signature**, a tuple of C*n entries in {+1, -1}, circle-major (circle c, link i at
  position ``c*n + i``). For circle c and link i take the sample k of the trajectory where the
  circle's centre is closest to link i's segment; the entry is the sign of the 2-D cross
  product ``d x (o - p)`` there, with ``p`` link i's proximal joint, ``d`` the link's direction
  (distal joint minus ``p``) and ``o`` the circle's centre: +1 when the centre lies to the left
  of the link's line (counter-clockwise side), -1 when to the right (0 counts as +1). With no
  circles the signature is the empty tuple.
- the **path**: both joint-space paths resampled by arc length to `PATH_POINTS` points; two
  optima are the same mode iff their signatures are equal and these resampled paths are within
  ``tol`` rad of each other (max-abs over points and joints). See `same_mode`.
"""

from __future__ import annotations

import numpy as np

from armtraj.arm import Arm, joint_positions_np
from armtraj.geometry import segment_point_distance

#: Points of the arc-length resampling that `same_mode` compares paths on.
PATH_POINTS = 20


def signature(arm: Arm, q: np.ndarray, circles: np.ndarray) -> tuple[int, ...]:
    """The homotopy signature of joint trajectory ``q`` (T, n) around ``circles`` (C, 3).

    A tuple of C*n entries +1/-1, circle-major (module docstring); empty with no circles."""
    q = np.asarray(q, float)
    circles = np.asarray(circles, float).reshape(-1, 3)
    if len(circles) == 0:
        return ()
    p = joint_positions_np(arm, q)  # (T, n+1, 2)
    a, b = p[:, :-1, None, :], p[:, 1:, None, :]  # (T, n, 1, 2)
    centres = circles[:, :2]  # (C, 2)
    dist = segment_point_distance(a, b, centres)  # (T, n, C)
    k = np.argmin(dist, axis=0)  # (n, C): the sample where circle c is closest to link i
    links = np.arange(q.shape[1])[:, None]
    d = (b - a)[k, links, 0]  # (n, C, 2)
    v = centres[None, :, :] - a[k, links, 0]  # (n, C, 2)
    cross = d[..., 0] * v[..., 1] - d[..., 1] * v[..., 0]  # (n, C)
    side = np.where(cross >= 0.0, 1, -1)
    return tuple(int(s) for s in side.T.reshape(-1))  # circle-major


def resample_path(q: np.ndarray, points: int = PATH_POINTS) -> np.ndarray:
    """Joint path ``q`` (T, n) at ``points`` points equally spaced in joint-space arc length."""
    q = np.asarray(q, float)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    if s[-1] <= 0.0:  # a path that does not move: every point is the start
        return np.repeat(q[:1], points, axis=0)
    u = np.linspace(0.0, s[-1], points)
    return np.stack([np.interp(u, s, q[:, j]) for j in range(q.shape[1])], axis=1)


def same_mode(
    a_q: np.ndarray,
    a_sig: tuple[int, ...] | list[int],
    b_q: np.ndarray,
    b_sig: tuple[int, ...] | list[int],
    tol: float = 0.1,
) -> bool:
    """Whether two optima are the same mode: equal signatures and arc-length-resampled paths
    within ``tol`` rad max-abs (the path test tells elbow up from elbow down without circles)."""
    if tuple(a_sig) != tuple(b_sig):
        return False
    gap = np.max(np.abs(resample_path(a_q) - resample_path(b_q)))
    return bool(gap <= tol)
