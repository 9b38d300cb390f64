"""Figures in the style of the paper's Fig. 4: the arm over its path, and its time series."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from armtraj.arm import joint_positions_np, tool_velocity_np
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory


def pyplot():
    """matplotlib's ``pyplot`` on the Agg backend (files, no display), imported on first use."""
    import matplotlib  # heavy: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: matplotlib

    return plt


def draw_scene(ax, problem: Problem, *, goal: bool = True) -> None:
    """Body profile, circles (with their clearance) and the goal pose on ``ax``."""
    from matplotlib.patches import Circle  # heavy: matplotlib

    reach = sum(problem.arm.lengths)
    if problem.body is not None:
        x = np.linspace(*problem.body.x_range, 300)
        y = problem.body.height(x)
        ax.fill_between(x, y, y.min() - 0.05, color="#f2c94c", alpha=0.5, lw=0)
        ax.plot(x, y, color="#b8860b", lw=1.5, label="body")
    for i, (cx, cy, r) in enumerate(problem.circles):
        label = "circle" if i == 0 else None
        ax.add_patch(Circle((cx, cy), r, color="#27ae60", alpha=0.8, label=label))
        ax.add_patch(Circle((cx, cy), r + problem.clearance, fill=False, ls=":", color="#27ae60"))
    if goal:
        g = joint_positions_np(problem.arm, np.asarray(problem.goal))
        ax.plot(g[:, 0], g[:, 1], "--", color="0.4", lw=1, label="goal")
    ax.plot(0, 0, "ks", ms=6)
    ax.set_aspect("equal")
    lo, hi = -reach - 0.03, reach + 0.03
    if problem.body is not None:  # show the whole profile, not just the arm's reach
        lo, hi = min(lo, problem.body.x_range[0] - 0.01), max(hi, problem.body.x_range[1] + 0.01)
    ax.set_xlim(lo, hi)
    ax.set_ylim(-0.1, reach + 0.03)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_arm_path(ax, problem: Problem, traj: Trajectory, snapshots: int = 9, color=None) -> None:
    """The arm at several instants (links coloured in turn) and the tool's path."""
    if not len(traj.t):
        return
    p = joint_positions_np(problem.arm, traj.q)
    ax.plot(p[:, -1, 0], p[:, -1, 1], color=color or "k", lw=1, alpha=0.7)
    link_colors = ["#2f80ed", "#eb5757", "#9b51e0", "#f2994a"]
    for k in np.linspace(0, len(traj.t) - 1, snapshots).round().astype(int):
        for i in range(problem.arm.n):
            ax.plot(
                p[k, i : i + 2, 0],
                p[k, i : i + 2, 1],
                color=link_colors[i % 4],
                lw=2,
                alpha=0.35 + 0.65 * k / (len(traj.t) - 1),
                solid_capstyle="round",
            )


def plot_trajectory(problem: Problem, traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Paper Fig. 4: (a) the arm over its path, (b) angles, speeds and torques with limits."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 5.5), layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=[1.15, 1])
    ax = fig.add_subplot(grid[:, 0])
    draw_scene(ax, problem)
    draw_arm_path(ax, problem, traj)
    ax.legend(loc="upper right", fontsize=8)
    label = f"{traj.method}, {traj.status}"
    if len(traj.t):
        label += f", t_f = {traj.t_f:.4f} s"
    ax.set_title(f"{title}  ({label})" if title else label, fontsize=10)
    arm = problem.arm
    names = [f"joint {i + 1}" for i in range(arm.n)]
    axes = [fig.add_subplot(grid[r, 1]) for r in range(3)]
    if len(traj.t):
        for i in range(arm.n):
            (line,) = axes[0].plot(traj.t, traj.q[:, i], label=names[i])
            axes[0].axhline(problem.goal[i], color=line.get_color(), ls=":", lw=0.8)
            axes[1].plot(traj.t, traj.qd[:, i], color=line.get_color())
            for s in (-1, 1):
                axes[1].axhline(s * arm.velocity_limit[i], color=line.get_color(), ls="--", lw=0.8)
                axes[2].axhline(s * arm.torque_limit[i], color=line.get_color(), ls="--", lw=0.8)
            tau = np.append(traj.tau[:, i], traj.tau[-1, i])
            axes[2].step(traj.t, tau, where="post", color=line.get_color())
    if len(traj.t) and problem.tool_speed_limit is not None:
        draw_tool_speed(axes[1], problem, traj)
    axes[0].set_ylabel("angle (rad)")
    axes[1].set_ylabel("speed (rad/s)")
    axes[2].set_ylabel("torque (N m)")
    axes[2].set_xlabel("t (s)")
    axes[0].legend(fontsize=8, loc="best")
    for a in axes:
        a.grid(alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_tool_speed(ax, problem: Problem, traj: Trajectory) -> None:
    """The tool's speed at the knots and the task's tool-speed limit, on a twin axis (m/s)
    of the joint-speed panel ``ax``."""
    speed = np.linalg.norm(tool_velocity_np(problem.arm, traj.q, traj.qd), axis=-1)
    limit = problem.tool_speed_limit
    tool = ax.twinx()
    tool.plot(traj.t, speed, color="k", lw=1, label="tool")
    tool.axhline(limit, color="k", ls="-.", lw=0.8, label="tool limit")
    tool.set_ylim(0.0, 1.1 * max(limit, float(speed.max())))
    tool.set_ylabel("tool (m/s)")
    tool.legend(fontsize=8, loc="upper right")


def plot_paths(
    problem: Problem, trajs: Sequence[tuple[str, Trajectory]], path: str | Path, title: str = ""
) -> Path:
    """Several methods' tool paths over one task's obstacles."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5), layout="constrained")
    draw_scene(ax, problem)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (name, traj), color in zip(trajs, colors * 4, strict=False):
        if len(traj.t):
            p = joint_positions_np(problem.arm, traj.q)
            ax.plot(
                p[:, -1, 0], p[:, -1, 1], color=color, lw=1.5, label=f"{name} ({traj.t_f:.3f} s)"
            )
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(title, fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
