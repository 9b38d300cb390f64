"""The free-space certificate of infeasibility (armtraj.certify)."""

from __future__ import annotations

import numpy as np
import pytest

from armtraj.check.certificate import CertifyConfig, free_map, proves_disconnected
from armtraj.check.verifier import verify
from armtraj.datagen.distributions import get_distribution
from armtraj.ocp.exact import solve
from armtraj.paper import load_case
from armtraj.problem import Problem


def test_a_walled_off_goal_is_proved_unreachable(walled):
    problem = Problem.from_dict(walled)
    assert proves_disconnected(problem)
    # without the circle, or without the body that closes the way round, nothing is proved
    assert not proves_disconnected(Problem.from_dict({**walled, "circles": []}))
    assert not proves_disconnected(Problem.from_dict({**walled, "body": None}))


def test_tasks_with_a_verified_trajectory_are_never_proved_unreachable():
    # Soundness on tasks with a witness: the paper's cases and seeded hera-reach draws that
    # the exact solver solves and the reference verifier accepts.
    tasks = [load_case(c) for c in (1, 2, 3, 4)] + get_distribution("hera-reach").samples(3, 12)
    witnessed = 0
    for problem in tasks:
        traj = solve(problem, starts=1)
        if traj.status == "ok" and verify(problem, traj).feasible:
            witnessed += 1
            assert not proves_disconnected(problem), problem
    assert witnessed >= 10


def test_the_map_keeps_start_and_goal_free_and_blocks_the_body(walled):
    problem = Problem.from_dict(walled)
    cfg = CertifyConfig()
    free = free_map(problem, cfg)
    assert free.shape == (cfg.strips, cfg.cells)
    q1 = -np.pi + (np.arange(cfg.strips) + 0.5) * 2 * np.pi / cfg.strips
    down = np.argmin(np.abs(q1 + np.pi / 2))  # link 1 pointing straight into the body
    assert not free[down].any()
    assert free[np.argmin(np.abs(q1 - 2.356))].any()


def test_other_arms_are_not_covered(walled):
    problem = Problem.from_dict(
        {**walled, "arm": "planar3", "start": [2.356, 0.0, 0.0], "goal": [0.8, 0.0, 0.0]}
    )
    assert not proves_disconnected(problem)


@pytest.mark.parametrize("bad", [{"strips": 2}, {"cells": 0}])
def test_config_rejects_too_coarse_maps(bad):
    with pytest.raises(ValueError):
        CertifyConfig(**bad)
