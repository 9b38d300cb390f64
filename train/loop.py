"""Training the trajectory network on a dataset of exact solutions.

Seeded and resumable: each epoch writes the checkpoint (safetensors + JSON), the optimiser
and scheduler state and a metrics line; rerunning the same command continues from there and
gives the same weights as an uninterrupted run.

With ``heads = K > 1`` the network predicts K trajectories and a score for each, trained
against every distinct local optimum (mode) of a task with a winner-takes-all loss
(`multi_head_loss`): each mode pulls only its nearest head, so heads specialise on modes
instead of averaging them. With K = 1 the loss is the plain weighted MSE against the best mode.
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
from armtraj.models.network import (
    NetConfig,
    TrajectoryNet,
    circle_features,
    task_features,
    top_head,
)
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
    #: train on the records of the first this many tasks only, validate on the whole split
    #: (0: all): a learning curve's points, by dataset size
    max_tasks: int = 0
    seed: int = 0
    threads: int = 1  #: torch CPU threads
    heads: int = 1  #: K output heads (hypotheses); K > 1 trains winner-takes-all over modes
    wta_relax: float = 0.05  #: K > 1: weight of the mean over all heads, so no head dies
    score_weight: float = 0.1  #: K > 1: weight of the score cross-entropy (head nearest mode 0)

    def __post_init__(self) -> None:
        if self.param not in ("knots", "spline"):
            raise ValueError(f"param: 'knots' or 'spline', got {self.param!r}")
        if min(self.epochs, self.batch_size, self.patience, self.threads) < 1 or self.lr <= 0:
            raise ValueError("epochs, batch_size, patience, threads and lr must be positive")
        if self.heads < 1 or self.wta_relax < 0 or self.score_weight < 0:
            raise ValueError("heads must be >= 1, wta_relax and score_weight >= 0")
        if self.max_train < 0 or self.max_tasks < 0:
            raise ValueError("max_train and max_tasks must not be negative (0: all)")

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


MODE_KEYS = ("n_modes", "mode_t_f", "mode_t", "mode_q", "mode_qd", "mode_tau")


def mode_arrays(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-record modes (local optima, best first) of dataset arrays.

    Uses the dataset's ``n_modes``, ``mode_t_f``, ``mode_q``, ... when it has them; otherwise
    one mode per record, the main solution.
    """
    if all(k in arrays for k in MODE_KEYS):
        return {k: arrays[k] for k in MODE_KEYS}
    return {
        "n_modes": np.ones(len(arrays["t_f"]), np.int64),
        "mode_t_f": np.asarray(arrays["t_f"], float)[:, None],
        **{f"mode_{k}": np.asarray(arrays[k])[:, None] for k in ("t", "q", "qd", "tau")},
    }


def mode_targets(
    arrays: dict[str, np.ndarray], y: np.ndarray, param: Parameterisation, vmax, tau_max
) -> tuple[np.ndarray, np.ndarray]:
    """Encoded modes (R, M, D) and which are real (R, M); padded modes are zeros, masked out.

    Mode 0 is the main solution's encoding ``y`` itself (the dataset's mode 0 equals it), so a
    single-head model sees exactly the targets it always had.
    """
    modes = mode_arrays(arrays)
    R, M = modes["mode_t_f"].shape
    valid = (np.arange(M)[None, :] < modes["n_modes"][:, None]) & np.isfinite(modes["mode_t_f"])
    valid[:, 0] = True
    out = np.zeros((R, M, y.shape[1]))
    out[:, 0] = y
    for m in range(1, M):
        rows = np.flatnonzero(valid[:, m])
        if len(rows):  # encode real modes only: NaN pads would poison the spline fit
            out[rows, m] = param.encode(
                arrays["start"][rows],
                arrays["goal"][rows],
                modes["mode_t_f"][rows, m],
                modes["mode_q"][rows, m],
                modes["mode_qd"][rows, m],
                modes["mode_tau"][rows, m],
                vmax,
                tau_max,
            )
    return out, valid


def head_errors(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted MSE (B, K, M) of every head (B, K, D) against every mode (B, M, D)."""
    return (((pred[:, :, None] - target[:, None]) ** 2) * weights).mean(-1)


def multi_head_loss(
    pred: torch.Tensor,
    logits: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    weights: torch.Tensor,
    relax: float,
    score_weight: float,
) -> torch.Tensor:
    """Winner-takes-all (multiple-choice) loss in normalised output space.

    For each record and each real mode m: min over heads of the weighted MSE, plus ``relax``
    times its mean over heads (keeps losing heads trained, so none dies); averaged over the
    record's modes, then over records. Plus ``score_weight`` times the cross-entropy of the
    logits against the head nearest to mode 0 (the best mode), so the top score picks it.
    """
    err = head_errors(pred, target, weights)  # (B, K, M)
    per_mode = err.min(1).values + relax * err.mean(1)
    v = valid.to(err.dtype)
    wta = ((per_mode * v).sum(1) / v.sum(1)).mean()
    best_head = err[:, :, 0].detach().argmin(1)
    return wta + score_weight * torch.nn.functional.cross_entropy(logits, best_head)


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
    defaults = asdict(TrainConfig())  # runs written before a field existed had its default
    if config_path.exists() and {**defaults, **read_json(config_path, "run config")} != asdict(cfg):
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
    if cfg.max_tasks:
        first = train_arrays["index"] < cfg.max_tasks
        train_arrays = {k: v[first] for k, v in train_arrays.items()}
    if cfg.max_train:
        train_arrays = {k: v[: cfg.max_train] for k, v in train_arrays.items()}
    if len(train_arrays["t_f"]) < 2 or len(val_arrays["t_f"]) < 1:
        raise ValueError(
            f"{cfg.data}: too few solved records to train "
            f"({len(train_arrays['t_f'])} train, {len(val_arrays['t_f'])} val)"
        )
    tr = prepare(train_arrays, param, vmax, tau_max)
    va = prepare(val_arrays, param, vmax, tau_max)
    stats = normalisation(*tr)  # of the main solutions: unchanged by modes, identical for K = 1
    max_circles = tr[1].shape[1]
    net = TrajectoryNet(
        NetConfig(arm.n, max_circles, param.size, cfg.width, cfg.depth, cfg.circle_width, cfg.heads)
    )
    net.set_normalisation(stats)

    def modes(arrays, parts):
        ym, valid = mode_targets(arrays, parts[3], param, vmax, tau_max)
        ym = (ym - stats["out_mean"]) / stats["out_std"]
        return torch.as_tensor(ym, dtype=torch.float32), torch.as_tensor(valid)

    Ytr, Vtr = modes(train_arrays, tr)
    Yva, Vva = modes(val_arrays, va)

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

    def batch_loss(idx):
        if cfg.heads == 1:  # today's loss against the best mode, unchanged
            return loss_fn(net(Xtr[0][idx], Xtr[1][idx], Xtr[2][idx]), Xtr[3][idx])
        pred, logits = net.forward_heads(Xtr[0][idx], Xtr[1][idx], Xtr[2][idx])
        return multi_head_loss(
            pred, logits, Ytr[idx], Vtr[idx], weights, cfg.wta_relax, cfg.score_weight
        )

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
            loss = batch_loss(idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        net.eval()
        with torch.no_grad():
            heads_va, logits_va = net.forward_heads(Xva[0], Xva[1], Xva[2])
            pv = top_head(heads_va, logits_va)
            if cfg.heads == 1:
                val = float(loss_fn(pv, Xva[3]))
            else:  # the training objective, so early stopping follows it
                val = float(
                    multi_head_loss(
                        heads_va, logits_va, Yva, Vva, weights, cfg.wta_relax, cfg.score_weight
                    )
                )
            tf_err = _tf_rel_err(pv[:, 0], torch.as_tensor(va[3][:, 0]), stats)
            extra = _head_metrics(heads_va, logits_va, Yva, Vva, weights, loss_fn, stats)
        elapsed += time.perf_counter() - began
        improved = val < best
        best, stale = (val, 0) if improved else (best, stale + 1)
        last = {
            "epoch": epoch + 1,
            "train_loss": total / n_train,
            "val_loss": val,
            "val_tf_rel_err_median": float(tf_err.median()),
            **extra,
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
                **{k: v for k, v in extra.items() if k.startswith("val_oracle")},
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


def _tf_rel_err(pred: torch.Tensor, target_log_tf: torch.Tensor, stats) -> torch.Tensor:
    """|t_f / t_f* - 1| from the normalised prediction and the target's raw log t_f."""
    log_tf = pred * stats["out_std"][0] + stats["out_mean"][0]
    return (torch.exp(log_tf) / target_log_tf.exp() - 1).abs()


def _raw_log_tf(target: torch.Tensor, stats) -> torch.Tensor:
    """Raw log t_f of normalised targets."""
    return target * stats["out_std"][0] + stats["out_mean"][0]


def _head_metrics(heads, logits, target, valid, weights, loss_fn, stats) -> dict[str, float]:
    """Validation metrics beyond the top-scored head's (all in normalised output space).

    K > 1: ``val_top_loss`` (weighted MSE of the top-scored head against mode 0), and the
    oracle's (the best head per record against mode 0): ``val_oracle_loss``,
    ``val_oracle_tf_rel_err_median``. When records have several modes (any K):
    ``val_modes_covered``, the mean over those records of the fraction of their modes that
    some head is nearer to than to any other mode of the record, and
    ``val_mode_tf_rel_err_median``, the median over those records of the mean over their modes
    of the best head's relative t_f error.
    """
    out: dict[str, float] = {}
    K = heads.shape[1]
    if K > 1:
        out["val_top_loss"] = float(loss_fn(top_head(heads, logits), target[:, 0]))
        err0 = head_errors(heads, target[:, :1], weights)[:, :, 0]  # (B, K)
        best = err0.argmin(1)
        rows = torch.arange(len(heads))
        out["val_oracle_loss"] = float(err0[rows, best].mean())
        oracle_tf = _tf_rel_err(heads[rows, best, 0], _raw_log_tf(target[:, 0, 0], stats), stats)
        out["val_oracle_tf_rel_err_median"] = float(oracle_tf.median())
    multi = valid.sum(1) > 1
    if multi.any():
        h, t, v = heads[multi], target[multi], valid[multi]
        err = head_errors(h, t, weights).masked_fill(~v[:, None], torch.inf)  # (B, K, M)
        nearest = err.argmin(2)  # each head's nearest real mode
        won = torch.zeros_like(v)
        won.scatter_(1, nearest, torch.ones_like(nearest, dtype=torch.bool))
        out["val_modes_covered"] = float(((won & v).sum(1) / v.sum(1)).mean())
        tf = _tf_rel_err(h[:, :, None, 0], _raw_log_tf(t[:, None, :, 0], stats), stats)
        tf = tf.amin(1)  # (B, M): the best head per mode
        tf = (tf * v).sum(1) / v.sum(1)
        out["val_mode_tf_rel_err_median"] = float(tf.median())
    return out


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
