"""`armtraj dataset plot`: what a dataset holds, at a glance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from armtraj.datagen import store
from armtraj.datagen.dataset import load_arrays, load_record
from armtraj.plotting import draw_arm_path, draw_scene, pyplot

_COLORS = {0: "tab:green", 1: "tab:red", 2: "tab:gray"}


def plot_dataset(root: str | Path, out: str | Path, *, examples: int = 4) -> Path:
    """Goals by status, circle centres and sizes, t_f histogram, a few solved trajectories.

    Examples are the first solved records in index order, so the figure is reproducible.
    """
    plt = pyplot()
    root, out = Path(root), Path(out)
    store.read_meta(root)
    data = load_arrays(root, None, solved_only=False)
    if not len(data["index"]):
        raise store.StoreError(f"{root}: no committed shards to plot yet")
    examples = max(0, examples)
    cols = max(4, examples)
    fig, axes = plt.subplots(2, cols, figsize=(3.6 * cols, 7.2), squeeze=False)
    for ax in axes[0, 4:]:
        ax.axis("off")

    ax = axes[0, 0]
    status = data["status"]
    for code, name in store.STATUS_NAMES.items():
        sel = status == code
        if sel.any():
            ax.scatter(
                data["goal"][sel, 0],
                data["goal"][sel, 1],
                s=6,
                c=_COLORS[code],
                label=f"{name} ({int(sel.sum())})",
            )
    ax.set(xlabel="goal q1 (rad)", ylabel="goal q2 (rad)", title="goals by status")
    ax.legend(fontsize=7)

    ax = axes[0, 1]
    circles = data["circles"][data["circle_mask"]]
    if len(circles):
        ax.scatter(circles[:, 0], circles[:, 1], s=(circles[:, 2] * 400) ** 2, alpha=0.3)
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"circle centres ({len(circles)})")

    ax = axes[0, 2]
    good = (status == 0) & data["feasible"]
    if good.any():
        ax.hist(data["t_f"][good], bins=30, color="tab:blue")
    ax.set(xlabel="t_f (s)", ylabel="records", title=f"t_f of {int(good.sum())} solved")

    ax = axes[0, 3]
    counts = np.bincount(data["circle_mask"].sum(axis=1), minlength=data["circles"].shape[1] + 1)
    ax.bar(np.arange(len(counts)), counts, color="tab:purple")
    ax.set(xlabel="circles per task", ylabel="records", title="circle count")

    shown = [int(i) for i in data["index"][good][:examples]]
    for k, ax in enumerate(axes[1]):
        if k >= len(shown):
            ax.axis("off")
            continue
        problem, traj, _ = load_record(root, shown[k])
        draw_scene(ax, problem)
        draw_arm_path(ax, problem, traj)
        ax.set_title(f"#{shown[k]}: t_f {traj.t_f:.3f} s", fontsize=9)
    fig.suptitle(f"{root.name}: {len(status)} records")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
