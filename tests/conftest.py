"""Fixtures shared by several test files."""

from __future__ import annotations

import numpy as np
import pytest

#: A circle across link 1's sweep between start (q1 = 2.356) and goal (q1 = 0.8): link 1
#: cannot pass it, and the way round the other side goes through the robot's body.
WALLED = {
    "schema": "armtraj.problem/1",
    "arm": "hera",
    "start": [2.356, 0.0],
    "goal": [0.8, 0.0],
    "circles": [[0.07 * np.cos(1.6), 0.07 * np.sin(1.6), 0.04]],
    "body": "hera",
}


@pytest.fixture
def walled() -> dict:
    """A task whose goal no collision-free path reaches (as a problem dict)."""
    return dict(WALLED)
