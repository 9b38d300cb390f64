"""The trajectory network: task in, trajectory parameterisation out.

The circles are a set (any count up to ``max_circles``, order-independent): each is embedded by
a shared MLP and pooled by masked sum and max (Deep Sets), then joined with the start/goal
features in an MLP trunk. Inputs and outputs are normalised with statistics stored in the
checkpoint, so the model is used on raw task numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

CIRCLE_FEATURES = 6  #: x, y, r, distance, cos(angle), sin(angle)


@dataclass(frozen=True)
class NetConfig:
    """Network shape."""

    n_joints: int = 2  #: arm joints
    max_circles: int = 3  #: padded circle slots
    out_size: int = 297  #: length of the parameterisation vector
    width: int = 256  #: trunk width
    depth: int = 3  #: trunk hidden layers
    circle_width: int = 64  #: circle embedding width

    def __post_init__(self) -> None:
        if min(self.n_joints, self.out_size, self.width, self.depth, self.circle_width) < 1:
            raise ValueError("NetConfig: all sizes must be positive")

    def to_dict(self) -> dict:
        """The shape as a mapping (a checkpoint's ``net``)."""
        return asdict(self)


def task_features(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Per-task vector (B, 4n): start, goal, goal - start, and |goal - start|."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    return np.concatenate([start, goal, goal - start, np.abs(goal - start)], axis=-1)


def circle_features(circles: np.ndarray) -> np.ndarray:
    """Per-circle features (B, C, 6) from [x, y, r]."""
    circles = np.asarray(circles, float)
    x, y, r = circles[..., 0], circles[..., 1], circles[..., 2]
    rho = np.hypot(x, y)
    angle = np.arctan2(y, x)
    return np.stack([x, y, r, rho, np.cos(angle), np.sin(angle)], axis=-1)


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1], strict=True):
        layers += [nn.Linear(a, b), nn.SiLU()]
    layers.append(nn.Linear(sizes[-2], sizes[-1]))
    return nn.Sequential(*layers)


class TrajectoryNet(nn.Module):
    """Deep Sets over circles + MLP trunk, with input/output normalisation buffers."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        task_in = 4 * cfg.n_joints
        self.circle_net = _mlp([CIRCLE_FEATURES, cfg.circle_width, cfg.circle_width])
        self.trunk = _mlp(
            [task_in + 2 * cfg.circle_width + 1] + [cfg.width] * cfg.depth + [cfg.out_size]
        )
        for name, size in (("task", task_in), ("circle", CIRCLE_FEATURES), ("out", cfg.out_size)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))

    def set_normalisation(self, stats: dict[str, np.ndarray]) -> None:
        """Copy the training statistics (`armtraj.train.loop.normalisation`) into the buffers."""
        for key, value in stats.items():
            getattr(self, key).copy_(torch.as_tensor(value, dtype=torch.float32))

    def forward(
        self, task: torch.Tensor, circles: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """Normalised prediction (B, out_size) from raw features; see ``predict`` for raw output."""
        t = (task - self.task_mean) / self.task_std
        c = (circles - self.circle_mean) / self.circle_std
        m = mask.to(t.dtype).unsqueeze(-1)
        e = self.circle_net(c) * m
        pooled_sum = e.sum(1)
        pooled_max = torch.where(m > 0, e, torch.full_like(e, -1e4)).amax(1)
        pooled_max = torch.where(m.sum(1) > 0, pooled_max, torch.zeros_like(pooled_max))
        count = m.sum(1) / self.cfg.max_circles
        return self.trunk(torch.cat([t, pooled_sum, pooled_max, count], dim=-1))

    def predict(
        self, task: torch.Tensor, circles: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """Prediction in the parameterisation's own units."""
        return self.forward(task, circles, mask) * self.out_std + self.out_mean
