"""The trajectory figure: what its panels draw."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from armtraj.arm import tool_velocity_np
from armtraj.paper import load_case
from armtraj.plotting import draw_tool_speed, plot_trajectory, pyplot
from armtraj.trajectory import Trajectory


def _line_motion(problem, t_f: float = 1.0, N: int = 20) -> Trajectory:
    """The straight joint-space line at constant speed (not feasible: a figure's input)."""
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    travel = np.subtract(problem.goal, problem.start)
    q = problem.start + s * travel
    qd = np.repeat(travel[None] / t_f, N + 1, axis=0)
    return Trajectory(t=s[:, 0] * t_f, q=q, qd=qd, tau=np.zeros((N, problem.arm.n)))


def test_the_speed_panel_draws_the_tools_speed_and_its_limit(tmp_path):
    problem = replace(load_case(1), tool_speed_limit=0.25)
    traj = _line_motion(problem)
    plt = pyplot()
    fig, ax = plt.subplots()
    draw_tool_speed(ax, problem, traj)
    twin = next(a for a in fig.axes if a is not ax)
    speed, limit = twin.get_lines()
    expected = np.linalg.norm(tool_velocity_np(problem.arm, traj.q, traj.qd), axis=-1)
    np.testing.assert_allclose(speed.get_ydata(), expected)
    assert set(limit.get_ydata()) == {0.25}
    assert twin.get_ylim()[1] >= max(0.25, expected.max())
    plt.close(fig)
    out = plot_trajectory(problem, traj, tmp_path / "limited.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
