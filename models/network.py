"""The trajectory network: task in, trajectory parameterisation out.

The circles are a set (any count up to ``max_circles``, order-independent): each is embedded by
a shared MLP and pooled by masked sum and max (Deep Sets), then joined with the start/goal
features in an MLP trunk. Inputs and outputs are normalised with statistics stored in the
checkpoint, so the model is used on raw task numbers.

With ``heads = K > 1`` the trunk's last layer gives K predictions and K scores (logits): one
task can have several locally optimal trajectories (round an obstacle either way), and one
head per mode avoids predicting their average, which lies on neither side. ``predict`` returns
the top-scored head, ``predict_heads`` all of them. With K = 1 the layer is exactly the
single-output one (no score), so checkpoints without ``heads`` load unchanged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy.special import expit, log_softmax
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
    heads: int = 1  #: K output heads (hypotheses), each with a score when K > 1

    def __post_init__(self) -> None:
        sizes = (self.n_joints, self.out_size, self.width, self.depth, self.circle_width)
        if min(*sizes, self.heads) < 1:
            raise ValueError("NetConfig: all sizes and heads must be positive")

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
        # K = 1 keeps the single-output layer (no score), the layout of older checkpoints.
        out = cfg.out_size if cfg.heads == 1 else cfg.heads * (cfg.out_size + 1)
        self.trunk = _mlp([task_in + 2 * cfg.circle_width + 1] + [cfg.width] * cfg.depth + [out])
        for name, size in (("task", task_in), ("circle", CIRCLE_FEATURES), ("out", cfg.out_size)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))

    def set_normalisation(self, stats: dict[str, np.ndarray]) -> None:
        """Copy the training statistics (`armtraj.train.loop.normalisation`) into the buffers."""
        for key, value in stats.items():
            getattr(self, key).copy_(torch.as_tensor(value, dtype=torch.float32))

    def forward_heads(
        self, task: torch.Tensor, circles: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised predictions (B, K, out_size) and score logits (B, K) from raw features.

        With K = 1 the logits are zeros (a single head is always chosen).
        """
        t = (task - self.task_mean) / self.task_std
        c = (circles - self.circle_mean) / self.circle_std
        m = mask.to(t.dtype).unsqueeze(-1)
        e = self.circle_net(c) * m
        pooled_sum = e.sum(1)
        pooled_max = torch.where(m > 0, e, torch.full_like(e, -1e4)).amax(1)
        pooled_max = torch.where(m.sum(1) > 0, pooled_max, torch.zeros_like(pooled_max))
        count = m.sum(1) / self.cfg.max_circles
        h = self.trunk(torch.cat([t, pooled_sum, pooled_max, count], dim=-1))
        K, D = self.cfg.heads, self.cfg.out_size
        if K == 1:
            return h.unsqueeze(1), h.new_zeros(len(h), 1)
        return h[:, : K * D].reshape(len(h), K, D), h[:, K * D :]

    def forward(
        self, task: torch.Tensor, circles: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """Normalised prediction (B, out_size) of the top-scored head; see ``predict``."""
        y, logits = self.forward_heads(task, circles, mask)
        return top_head(y, logits)

    def predict(
        self, task: torch.Tensor, circles: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """Prediction (B, out_size) of the top-scored head in the parameterisation's units."""
        return self.forward(task, circles, mask) * self.out_std + self.out_mean

    def predict_heads(
        self, task: torch.Tensor, circles: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every head's prediction (B, K, out_size) in the parameterisation's units, and the
        scores as log-probabilities (B, K) (log-softmax of the logits; zeros for K = 1)."""
        y, logits = self.forward_heads(task, circles, mask)
        return y * self.out_std + self.out_mean, torch.log_softmax(logits, dim=-1)


def top_head(y: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """The top-scored head's row (B, D) of per-head outputs (B, K, D) with logits (B, K)."""
    if y.shape[1] == 1:
        return y[:, 0]
    k = logits.argmax(-1)
    return y[torch.arange(len(y)), k]


class NumpyNet:
    """The trained network's inference in float64 numpy: `TrajectoryNet.predict_heads` without
    torch's per-call overhead (a planner calls it on one task at a time, where torch spends
    about 1 ms on six small layers and numpy a tenth of that)."""

    def __init__(self, net: TrajectoryNet):
        def layers(seq: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
            return [
                (m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy())
                for m in seq
                if isinstance(m, nn.Linear)
            ]

        self.cfg = net.cfg
        self._circle = layers(net.circle_net)
        self._trunk = layers(net.trunk)
        self._stats = {
            name: getattr(net, name).detach().double().numpy()
            for part in ("task", "circle", "out")
            for name in (f"{part}_mean", f"{part}_std")
        }

    def predict_heads(
        self, task: np.ndarray, circles: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """As `TrajectoryNet.predict_heads`, on numpy arrays: predictions (B, K, out_size) in
        the parameterisation's units and log-probability scores (B, K)."""
        s = self._stats
        t = (np.asarray(task, float) - s["task_mean"]) / s["task_std"]
        c = (np.asarray(circles, float) - s["circle_mean"]) / s["circle_std"]
        m = np.asarray(mask, float)[..., None]
        e = _mlp_np(self._circle, c) * m
        pooled_max = np.where(m > 0, e, -1e4).max(axis=1)
        pooled_max = np.where(m.sum(1) > 0, pooled_max, 0.0)
        count = m.sum(1) / self.cfg.max_circles
        h = _mlp_np(self._trunk, np.concatenate([t, e.sum(1), pooled_max, count], axis=-1))
        K, D = self.cfg.heads, self.cfg.out_size
        if K == 1:
            y, logits = h[:, None], np.zeros((len(h), 1))
        else:
            y, logits = h[:, : K * D].reshape(len(h), K, D), h[:, K * D :]
        return y * s["out_std"] + s["out_mean"], log_softmax(logits, axis=-1)


def _mlp_np(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """`_mlp`'s layers on numpy: affine maps with SiLU between them."""
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            x = x * expit(x)  # SiLU
    return x
