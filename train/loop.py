"""Training the trajectory network on a dataset of exact solutions.

Seeded and resumable: each epoch writes the checkpoint (safetensors + JSON), the optimiser
and scheduler state and a metrics line; rerunning the same command continues from there and
gives the same weights as an uninterrupted run.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from armtraj.datagen.dataset import load_arrays
from armtraj.datagen.store import read_meta
from armtraj.io import append_jsonl, dumps, read_json, read_jsonl, write_json
from armtraj.models.checkpoint import save_model
from armtraj.models.network import NetConfig, TrajectoryNet, circle_features, task_features
from armtraj.models.parameterisation import Parameterisation
from armtraj.ocp.structure import OCPConfig
from armtraj.plotting import pyplot
from armtraj.problem import parse_arm


@dataclass(frozen=True)
class TrainConfig:
    """Training settings of the trajectory network; every field can be set from a config file
    or `key=value` (an RL baseline's are `armtraj.envs.baselines.RLTrainConfig`)."""

    data: str = ""  #: dataset folder (armtraj datagen output)
    param: str = "knots"  #: parameterisation: "knots" or "spline"
    spline_coeffs: int = 8  #: B-spline coefficients per joint (spline only)
    width: int = 256  #: trunk width
    depth: int = 3  #: trunk hidden layers
    circle_width: int = 64  #: circle embedding width
    epochs: int = 300  #: maximum epochs
    batch_size: int = 128
    lr: float = 2e-3  #: peak learning rate (cosine decay to lr / 50)
    weight_decay: float = 1e-5
    tf_weight: float = 20.0  #: extra loss weight on log t_f, the quantity that matters most
    patience: int = 40  #: early stopping: epochs without validation improvement
    max_train: int = 0  #: use at most this many training records (0: all)
    seed: int = 0
    threads: int = 1  #: torch CPU threads

    def __post_init__(self) -> None:
        if self.param not in ("knots", "spline"):
            raise ValueError(f"param: 'knots' or 'spline', got {self.param!r}")
        if min(self.epochs, self.batch_size, self.patience, self.threads) < 1 or self.lr <= 0:
            raise ValueError("epochs, batch_size, patience, threads and lr must be positive")

    @classmethod
    def from_overrides(cls, base: dict[str, Any], overrides: list[str]) -> TrainConfig:
        """A config from a mapping plus `key=value` strings, with types from the fields."""
        types = {f.name: f.type for f in fields(cls)}
        values = dict(base)
        for item in overrides:
            key, sep, raw = item.partition("=")
            if not sep or key not in types:
                raise ValueError(
                    f"override {item!r}: expected key=value with key in {sorted(types)}"
                )
            kind = types[key]
            values[key] = raw if kind == "str" else (int(raw) if kind == "int" else float(raw))
        unknown = set(values) - set(types)
        if unknown:
            raise ValueError(f"config: unknown keys {sorted(unknown)}")
        return cls(**values)


def prepare(arrays: dict[str, np.ndarray], param: Parameterisation, vmax, tau_max):
    """Network inputs and targets from dataset arrays."""
    task = task_features(arrays["start"], arrays["goal"])
    mask = arrays["circle_mask"]
    circles = circle_features(np.where(mask[..., None], arrays["circles"], 0.0))  # pads are NaN
    y = param.encode(
        arrays["start"],
        arrays["goal"],
        arrays["t_f"],
        arrays["q"],
        arrays["qd"],
        arrays["tau"],
        vmax,
        tau_max,
    )
    return task, circles, mask, y


def normalisation(task, circles, mask, y) -> dict[str, np.ndarray]:
    """Means and standard deviations of inputs and targets (real circles only)."""
    c = circles[mask] if mask.any() else circles.reshape(-1, circles.shape[-1])
    return {
        "task_mean": task.mean(0),
        "task_std": task.std(0) + 1e-6,
        "circle_mean": c.mean(0),
        "circle_std": c.std(0) + 1e-6,
        "out_mean": y.mean(0),
        "out_std": y.std(0) + 1e-6,
    }


def train(
    cfg: TrainConfig,
    run: str | Path,
    *,
    command: str = "",
    progress: bool | None = None,
    epochs_now: int | None = None,
) -> dict:
    """Train (or resume) into ``run``; returns the last epoch's metrics.

    ``epochs_now`` stops after that many epochs in this call (a time budget); rerunning
    resumes, and the result equals an uninterrupted run.
    """
    run = Path(run)
    run.mkdir(parents=True, exist_ok=True)
    config_path = run / "config.json"
    if config_path.exists() and read_json(config_path, "run config") != asdict(cfg):
        raise ValueError(f"{run}: holds a run with a different config; use another --out")
    write_json(config_path, asdict(cfg))
    if command:
        (run / "command.txt").write_text(command + "\n")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)

    meta = read_meta(Path(cfg.data))
    job = meta["config"]
    arm = parse_arm(job["distribution"]["arm"])
    vmax, tau_max = np.asarray(arm.velocity_limit), np.asarray(arm.torque_limit)
    N = int(job.get("ocp", {}).get("N", OCPConfig().N))
    param = Parameterisation(cfg.param, N, arm.n, cfg.spline_coeffs)

    train_arrays = load_arrays(cfg.data, "train")
    val_arrays = load_arrays(cfg.data, "val")
    if cfg.max_train:
        train_arrays = {k: v[: cfg.max_train] for k, v in train_arrays.items()}
    if len(train_arrays["t_f"]) < 2 or len(val_arrays["t_f"]) < 1:
        raise ValueError(
            f"{cfg.data}: too few solved records to train "
            f"({len(train_arrays['t_f'])} train, {len(val_arrays['t_f'])} val)"
        )
    tr = prepare(train_arrays, param, vmax, tau_max)
    va = prepare(val_arrays, param, vmax, tau_max)
    stats = normalisation(*tr)
    max_circles = tr[1].shape[1]
    net = TrajectoryNet(
        NetConfig(arm.n, max_circles, param.size, cfg.width, cfg.depth, cfg.circle_width)
    )
    net.set_normalisation(stats)

    def tensors(parts):
        task, circles, mask, y = parts
        yn = (y - stats["out_mean"]) / stats["out_std"]
        return [torch.as_tensor(a, dtype=torch.float32) for a in (task, circles, mask)] + [
            torch.as_tensor(yn, dtype=torch.float32)
        ]

    Xtr, Xva = tensors(tr), tensors(va)
    weights = torch.ones(param.size)
    weights[0] = cfg.tf_weight

    def loss_fn(pred, target):
        return (((pred - target) ** 2) * weights).mean()

    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr / 50)
    state_path = run / "state.pt"
    start_epoch, best, stale, elapsed = 0, math.inf, 0, 0.0
    gen = torch.Generator().manual_seed(cfg.seed)
    if state_path.exists():  # resume: tensors and plain numbers only, never a pickled module
        state = torch.load(state_path, weights_only=True)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        gen.set_state(state["gen"])
        start_epoch, best, stale, elapsed = (
            state["epoch"],
            state["best"],
            state["stale"],
            state["elapsed"],
        )
    metrics_path = run / "metrics.jsonl"
    if start_epoch == 0 and metrics_path.exists():
        metrics_path.unlink()
    n_train = len(Xtr[0])
    show = sys.stderr.isatty() if progress is None else progress
    stop = cfg.epochs if epochs_now is None else min(cfg.epochs, start_epoch + epochs_now)
    if stale >= cfg.patience:  # an early-stopped run is finished: resuming trains no more
        stop = start_epoch
    bar = tqdm(
        range(start_epoch, stop),
        initial=start_epoch,
        total=cfg.epochs,
        disable=not show,
        desc="train",
    )
    last: dict = _last_metrics(metrics_path)
    for epoch in bar:
        began = time.perf_counter()
        net.train()
        perm = torch.randperm(n_train, generator=gen)
        total = 0.0
        for i in range(0, n_train, cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            pred = net(Xtr[0][idx], Xtr[1][idx], Xtr[2][idx])
            loss = loss_fn(pred, Xtr[3][idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss) * len(idx)
        sched.step()
        net.eval()
        with torch.no_grad():
            pv = net(Xva[0], Xva[1], Xva[2])
            val = float(loss_fn(pv, Xva[3]))
            log_tf = pv[:, 0] * stats["out_std"][0] + stats["out_mean"][0]
            tf_err = (torch.exp(log_tf) / torch.as_tensor(va[3][:, 0]).exp() - 1).abs()
        elapsed += time.perf_counter() - began
        improved = val < best
        best, stale = (val, 0) if improved else (best, stale + 1)
        last = {
            "epoch": epoch + 1,
            "train_loss": total / n_train,
            "val_loss": val,
            "val_tf_rel_err_median": float(tf_err.median()),
            "lr": sched.get_last_lr()[0],
            "best_val_loss": best,
            "train_time_s": round(elapsed, 2),
        }
        append_jsonl(metrics_path, last)
        if improved:
            save_model(
                run / "checkpoint",
                net,
                param,
                max_circles=max_circles,
                data=str(cfg.data),
                epoch=epoch + 1,
                val_loss=val,
                val_tf_rel_err_median=last["val_tf_rel_err_median"],
                n_train=n_train,
                n_val=len(Xva[0]),
            )
        torch.save(
            {
                "net": net.state_dict(),
                "opt": opt.state_dict(),
                "sched": sched.state_dict(),
                "gen": gen.get_state(),
                "epoch": epoch + 1,
                "best": best,
                "stale": stale,
                "elapsed": elapsed,
            },
            state_path.with_suffix(".tmp"),
        )
        state_path.with_suffix(".tmp").replace(state_path)
        bar.set_postfix(val=f"{val:.4f}", tf_err=f"{last['val_tf_rel_err_median']:.4f}")
        if not show:
            print(dumps(last), flush=True)
        if stale >= cfg.patience:
            break
    plot_losses(metrics_path, run / "loss.png")
    return last


def _last_metrics(path: Path) -> dict:
    rows = read_jsonl(path) if path.exists() else []
    return rows[-1] if rows else {}


def plot_losses(metrics_path: Path, out: Path) -> None:
    """Training and validation loss per epoch, from ``metrics.jsonl``."""
    rows = read_jsonl(metrics_path)
    if not rows:
        return
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    ep = [r["epoch"] for r in rows]
    ax.semilogy(ep, [r["train_loss"] for r in rows], label="train")
    ax.semilogy(ep, [r["val_loss"] for r in rows], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (normalised MSE)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(out, dpi=100)
    plt.close(fig)
