"""The exact geometry the checks are built on, against brute force."""

import numpy as np

from armtraj.geometry import segment_point_distance


def test_segment_point_distance_is_the_least_distance_to_the_segments_points():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(200, 2)), rng.normal(size=(200, 2))
    b[:10] = a[:10]  # degenerate segments: the distance to a point
    c = rng.normal(size=(200, 2))
    exact = segment_point_distance(a, b, c)
    s = np.linspace(0.0, 1.0, 20001)[:, None, None]
    sampled = np.linalg.norm(a + s * (b - a) - c, axis=-1).min(axis=0)
    assert np.all(exact <= sampled + 1e-12)
    assert np.all(sampled - exact < 1e-7)  # the samples' spacing: within 1e-4 of the closest


def test_segment_point_distance_broadcasts_links_against_centres():
    """The check's shapes: poses x links against circles, and one segment against one point."""
    rng = np.random.default_rng(4)
    p = rng.normal(size=(7, 3, 2))  # 7 poses, 2 links
    centres = rng.normal(size=(4, 2))
    grid = segment_point_distance(p[:, :-1, None], p[:, 1:, None], centres)
    assert grid.shape == (7, 2, 4)
    for i, link, k in np.ndindex(grid.shape):
        one = segment_point_distance(p[i, link], p[i, link + 1], centres[k])
        assert grid[i, link, k] == one
    assert segment_point_distance(np.zeros(2), np.array([1.0, 0.0]), np.array([0.5, 2.0])) == 2.0


def test_poses_clear_on_a_joint_space_grid_is_the_exact_gaps_against_the_clearance():
    """The grid's free cells (`poses_clear`, which skips the exact search where a point along
    a link already dips below the level) pose by pose against the exact gaps, on grids that
    fold the arm into the body and through the circles."""
    from armtraj.datagen.distributions import get_distribution
    from armtraj.geometry import body_gaps, pose_clearance, poses_clear

    axis = np.linspace(-np.pi + 0.05, np.pi - 0.05, 15)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    for i in range(10):
        problem = get_distribution("hera-reach").sample(13, i)
        arm, circles, body = problem.arm, problem.circles_array, problem.body
        assert body_gaps(arm, grid, body).min() < 0.0  # some cells dip into the body
        gaps = pose_clearance(arm, grid, circles, body)
        for level in (0.0, problem.clearance, problem.clearance + 0.001, float(np.median(gaps))):
            clear = poses_clear(arm, grid.reshape(15, 15, 2), circles, body, level)
            np.testing.assert_array_equal(clear, (gaps >= level).reshape(15, 15))


def _gap_by_roots(body, a, b):
    """The least gap of each segment over the profile's x range the textbook way: the gap as
    a polynomial in the segment parameter, its derivative's real roots by `np.roots`."""
    lo, hi = body.x_range
    out = np.full(len(a), np.inf)
    for i, (p, q) in enumerate(zip(a, b, strict=True)):
        dx, dy = q - p
        if dx == 0.0:
            if lo <= p[0] <= hi:
                out[i] = min(p[1], q[1]) - body.height(p[0])
            continue
        s0, s1 = sorted(((lo - p[0]) / dx, (hi - p[0]) / dx))
        s0, s1 = max(s0, 0.0), min(s1, 1.0)
        if s0 > s1:
            continue
        gap = np.poly1d([dy, p[1]]) - np.poly1d(np.asarray(body.poly))(np.poly1d([dx, p[0]]))
        roots = gap.deriv().roots
        s = [s0, s1, *(r.real for r in roots if abs(r.imag) < 1e-9 and s0 <= r.real <= s1)]
        s = np.array(s)
        out[i] = np.min(p[1] + s * dy - body.height(p[0] + s * dx))
    return out


def test_segment_body_gap_is_the_least_gap_along_each_segment():
    """The body's root search (Newton on the profile's concave pieces, `_stationary_minima`)
    against the roots of the composed polynomial, segment by segment, on the HERA profile and
    on profiles of other shapes: a concave parabola (one piece over the whole range), a cubic
    (one inflection), a convex parabola and a line (no piece: the ends alone). The segments
    hug the profile at every slope, stand vertical or nearly so, or are points."""
    from armtraj.geometry import Body, _segment_body_gap, hera_body

    bodies = [
        hera_body(),
        Body((-4.0, 0.1, 0.2), (-0.3, 0.2)),
        Body((30.0, 2.0, -1.0, 0.1), (-0.4, 0.1)),
        Body((3.0, 0.0, -0.1), (-0.3, 0.3)),
        Body((0.5, 0.05), (-0.3, 0.3)),
    ]
    rng = np.random.default_rng(11)
    for body in bodies:
        lo, hi = body.x_range
        x0 = rng.uniform(lo - 0.1, hi + 0.1, 1000)
        a = np.c_[x0, body.height(np.clip(x0, lo, hi)) + rng.uniform(-0.02, 0.03, 1000)]
        angle = rng.uniform(-np.pi, np.pi, 1000)
        b = a + rng.uniform(0.0, 0.5, 1000)[:, None] * np.c_[np.cos(angle), np.sin(angle)]
        b[:100, 0] = a[:100, 0]  # vertical
        b[100:120, 0] += 1e-14  # all but vertical
        b[120:130] = a[120:130]  # points
        exact, by_roots = _segment_body_gap(body, a, b), _gap_by_roots(body, a, b)
        np.testing.assert_array_equal(np.isinf(exact), np.isinf(by_roots))
        finite = np.isfinite(exact)
        np.testing.assert_allclose(exact[finite], by_roots[finite], rtol=0, atol=1e-11)
        # and no sample along a segment is lower
        s = np.linspace(0.0, 1.0, 2001)[:, None]
        x, y = a[:, 0] + s * (b - a)[:, 0], a[:, 1] + s * (b - a)[:, 1]
        sampled = np.where((x >= lo) & (x <= hi), y - body.height(x), np.inf).min(axis=0)
        assert np.all(exact <= sampled + 1e-12)
