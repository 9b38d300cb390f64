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
