"""Multi-hypothesis network: K heads with scores, winner-takes-all training over modes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import run_cli

from armtraj.datagen.dataset import load_arrays
from armtraj.models.checkpoint import load_model, save_model
from armtraj.models.network import NetConfig, NumpyNet, TrajectoryNet
from armtraj.models.parameterisation import Parameterisation
from armtraj.train import loop
from armtraj.train.loop import TrainConfig, mode_targets, multi_head_loss, prepare, train

pytestmark = pytest.mark.timeout(300)

#: TrainConfig fields added with multi-head networks.
NEW_FIELDS = ("heads", "wta_relax", "score_weight", "max_tasks")


armtraj = run_cli


@pytest.fixture(scope="module")
def dataset(tiny_dataset) -> Path:
    """The planner tests' 24 hera-reach tasks, solved once per session by the real datagen job."""
    return tiny_dataset(24, 8)


def _inputs(B: int, n: int = 2, C: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(B, C, generator=g) < 0.5
    return torch.randn(B, 4 * n, generator=g), torch.randn(B, C, 6, generator=g), mask


def _old_predict(net: TrajectoryNet, task, circles, mask) -> torch.Tensor:
    """The single-output forward pass as it was before heads existed."""
    t = (task - net.task_mean) / net.task_std
    c = (circles - net.circle_mean) / net.circle_std
    m = mask.to(t.dtype).unsqueeze(-1)
    e = net.circle_net(c) * m
    pooled_max = torch.where(m > 0, e, torch.full_like(e, -1e4)).amax(1)
    pooled_max = torch.where(m.sum(1) > 0, pooled_max, torch.zeros_like(pooled_max))
    feats = torch.cat([t, e.sum(1), pooled_max, m.sum(1) / net.cfg.max_circles], dim=-1)
    return net.trunk(feats) * net.out_std + net.out_mean


def test_old_checkpoint_loads_as_one_head_bit_identically(tmp_path):
    old = tmp_path / "old"
    param = Parameterisation("knots", 50, 2, 8)
    torch.manual_seed(0)
    save_model(old, TrajectoryNet(NetConfig(out_size=param.size)), param)
    meta = json.loads((old / "model.json").read_text())
    meta["net"].pop("heads", None)  # as written before multi-head networks
    (old / "model.json").write_text(json.dumps(meta))
    model = load_model(old)
    assert model.net.cfg.heads == 1
    x = _inputs(16)
    with torch.no_grad():
        y = model.net.predict(*x)
        heads, scores = model.net.predict_heads(*x)
        assert torch.equal(y, _old_predict(model.net, *x))
    assert heads.shape == (16, 1, model.param.size) and torch.equal(heads[:, 0], y)
    assert torch.equal(scores, torch.zeros(16, 1))


def test_three_heads_shapes_and_top_head():
    net = TrajectoryNet(NetConfig(out_size=5, width=16, depth=2, circle_width=8, heads=3))
    assert net.trunk[-1].out_features == 3 * 6  # 3 x 5 outputs + 3 logits
    x = _inputs(7)
    with torch.no_grad():
        heads, scores = net.predict_heads(*x)
        y = net.predict(*x)
    assert heads.shape == (7, 3, 5) and scores.shape == (7, 3) and y.shape == (7, 5)
    assert torch.allclose(scores.logsumexp(-1), torch.zeros(7), atol=1e-6)
    assert torch.equal(y, heads[torch.arange(7), scores.argmax(-1)])
    with pytest.raises(ValueError, match="heads"):
        NetConfig(heads=0)


@pytest.mark.parametrize("heads", [1, 3])
def test_numpy_inference_matches_torch(heads):
    """The planner's numpy forward pass is the network's, heads, scores and normalisation."""
    torch.manual_seed(heads)
    net = TrajectoryNet(NetConfig(out_size=5, width=16, depth=2, circle_width=8, heads=heads))
    stats = {
        f"{part}_{kind}": np.random.default_rng(heads).uniform(0.5, 2.0, size)
        for part, size in (("task", 8), ("circle", 6), ("out", 5))
        for kind in ("mean", "std")
    }
    net.set_normalisation(stats)
    net = net.double()
    x = _inputs(9)
    x[2][0] = False  # a task without circles: the max pool's empty case
    with torch.no_grad():
        heads_t, scores_t = net.predict_heads(x[0].double(), x[1].double(), x[2])
    heads_np, scores_np = NumpyNet(net).predict_heads(*(v.numpy() for v in x))
    np.testing.assert_allclose(heads_np, heads_t.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(scores_np, scores_t.numpy(), rtol=0, atol=1e-12)


def test_one_head_loss_is_the_plain_weighted_mse():
    g = torch.Generator().manual_seed(1)
    pred, target = torch.randn(9, 1, 4, generator=g), torch.randn(9, 1, 4, generator=g)
    w = torch.tensor([20.0, 1, 1, 1])
    plain = (((pred[:, 0] - target[:, 0]) ** 2) * w).mean()
    got = multi_head_loss(pred, torch.zeros(9, 1), target, torch.ones(9, 1, dtype=bool), w, 0, 1)
    assert torch.allclose(got, plain, rtol=1e-6)


def _fit_two_modes(heads: int) -> torch.Tensor:
    """Train on targets +1 and -1 (all outputs) for the same inputs; heads' outputs (B, K, D)."""
    torch.manual_seed(0)
    D = 3
    net = TrajectoryNet(
        NetConfig(max_circles=3, out_size=D, width=32, depth=2, circle_width=8, heads=heads)
    )
    x = _inputs(64, seed=2)
    target = torch.stack([torch.ones(64, D), -torch.ones(64, D)], dim=1)  # mode 0 is +1
    valid = torch.ones(64, 2, dtype=torch.bool)
    w = torch.ones(D)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(300):
        pred, logits = net.forward_heads(*x)
        loss = multi_head_loss(pred, logits, target, valid, w, 0.05, 0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        return net.predict_heads(*x)[0], net.predict(*x)


def test_winner_takes_all_puts_one_head_on_each_mode():
    heads, top = _fit_two_modes(2)
    means = heads.mean((0, 2)).sort().values
    assert abs(means[0] + 1) < 0.2 and abs(means[1] - 1) < 0.2, means
    assert (top - 1).abs().max() < 0.3  # the score picks the head of mode 0 (+1)
    single, _ = _fit_two_modes(1)
    assert single.mean().abs() < 0.2  # one head can only sit at the average


def test_mode_targets_use_modes_and_fall_back(dataset):
    loaded = load_arrays(dataset, "train")
    # Without mode keys (a loader from before modes): the main solution is the only mode.
    arrays = {k: v for k, v in loaded.items() if k != "n_modes" and not k.startswith("mode_")}
    R = len(arrays["t_f"])
    param = Parameterisation("knots", 50, 2)
    vmax, tau_max = np.array([4.16, 2.68]), np.array([9.9, 9.9])
    y = prepare(arrays, param, vmax, tau_max)[3]
    ym, valid = mode_targets(arrays, y, param, vmax, tau_max)
    assert ym.shape == (R, 1, param.size) and valid.all() and np.array_equal(ym[:, 0], y)
    with_modes = dict(arrays, **_two_modes(arrays))
    ym, valid = mode_targets(with_modes, y, param, vmax, tau_max)
    assert ym.shape == (R, 3, param.size) and np.array_equal(ym[:, 0], y)
    assert valid[:, 1].tolist() == [r % 2 == 0 for r in range(R)] and not valid[:, 2].any()
    assert np.isfinite(ym).all()
    r = 0
    other = param.encode(
        arrays["start"][:1],
        arrays["goal"][:1],
        with_modes["mode_t_f"][:1, 1],
        with_modes["mode_q"][:1, 1],
        with_modes["mode_qd"][:1, 1],
        with_modes["mode_tau"][:1, 1],
        vmax,
        tau_max,
    )
    assert np.allclose(ym[r, 1], other[0]) and not np.allclose(ym[r, 1], y[r])


def _two_modes(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Mode keys as the dataset will hold them: even records get a second, slower mode that
    bends the other way; a third slot is NaN padding."""
    R = len(arrays["t_f"])
    n_modes = np.where(np.arange(R) % 2 == 0, 2, 1)
    out = {"n_modes": n_modes, "mode_signature": np.zeros((R, 3, 2), np.int8)}
    bend = np.sin(np.linspace(0, np.pi, arrays["q"].shape[1]))[None, :, None]
    alt = {"t_f": arrays["t_f"] * 1.3, "t": arrays["t"] * 1.3, "q": arrays["q"] - 0.4 * bend}
    alt |= {"qd": arrays["qd"] / 1.3, "tau": -arrays["tau"]}
    for k in ("t_f", "t", "q", "qd", "tau"):
        main = np.asarray(arrays[k], float)
        stack = np.stack([main, alt[k], np.full_like(main, np.nan)], axis=1)
        stack[n_modes < 2, 1] = np.nan
        out[f"mode_{k}"] = stack
    return out


def test_training_uses_every_mode_and_logs_coverage(dataset, tmp_path, monkeypatch):
    def with_modes(root, split):
        arrays = load_arrays(root, split)
        return dict(arrays, **_two_modes(arrays))

    monkeypatch.setattr(loop, "load_arrays", with_modes)
    cfg = TrainConfig(data=str(dataset), epochs=3, width=16, circle_width=8, batch_size=4, heads=2)
    last = train(cfg, tmp_path / "run", progress=False)
    for key in ("val_top_loss", "val_oracle_loss", "val_oracle_tf_rel_err_median"):
        assert np.isfinite(last[key]), key
    assert 0 <= last["val_modes_covered"] <= 1
    assert np.isfinite(last["val_mode_tf_rel_err_median"])
    # the best head is never worse than the top-scored one; float32 sums differ in the 7th
    # digit when they are the same head
    assert last["val_oracle_loss"] <= last["val_top_loss"] * (1 + 1e-5) + 1e-9


def test_cli_trains_two_heads_and_the_checkpoint_predicts_them(dataset, tmp_path):
    out = tmp_path / "run"
    res = armtraj(
        "train",
        "--data",
        str(dataset),
        "--out",
        str(out),
        "epochs=4",
        "width=16",
        "circle_width=8",
        "batch_size=4",
        "heads=2",
        "wta_relax=0.1",
        "score_weight=0.2",
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    config = json.loads((out / "config.json").read_text())
    assert (config["heads"], config["wta_relax"], config["score_weight"]) == (2, 0.1, 0.2)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all("val_oracle_loss" in r for r in rows)
    model = load_model(out)
    assert model.net.cfg.heads == 2
    assert json.loads((out / "checkpoint" / "model.json").read_text())["net"]["heads"] == 2
    arrays = load_arrays(dataset, "val")
    task, circles, mask, _ = prepare(
        arrays, model.param, np.array([4.16, 2.68]), np.array([9.9, 9.9])
    )
    x = [torch.as_tensor(a, dtype=torch.float32) for a in (task, circles)] + [torch.as_tensor(mask)]
    with torch.no_grad():
        heads, scores = model.net.predict_heads(*x)
        top = model.net.predict(*x)
    assert heads.shape == (len(task), 2, model.param.size) and scores.shape == (len(task), 2)
    assert torch.equal(top, heads[torch.arange(len(task)), scores.argmax(-1)])
    guess = model.param.decode(
        heads[0, 1].numpy().astype(float),
        arrays["start"][0],
        arrays["goal"][0],
        np.array([4.16, 2.68]),
        np.array([9.9, 9.9]),
    )
    assert guess.t_f > 0 and np.isfinite(guess.q).all()


def test_heads_overrides_and_old_run_configs(dataset, tmp_path):
    cfg = TrainConfig.from_overrides(
        {"data": str(dataset)}, ["heads=4", "wta_relax=0.1", "score_weight=0"]
    )
    assert (cfg.heads, cfg.wta_relax, cfg.score_weight) == (4, 0.1, 0.0)
    with pytest.raises(ValueError, match="heads"):
        TrainConfig(heads=0)
    # A run folder written before the fields existed resumes with their defaults.
    one = TrainConfig(data=str(dataset), epochs=2, width=16, circle_width=8, batch_size=4)
    train(one, tmp_path / "run", progress=False, epochs_now=1)
    path = tmp_path / "run" / "config.json"
    old = {k: v for k, v in json.loads(path.read_text()).items() if k not in NEW_FIELDS}
    path.write_text(json.dumps(old))
    assert train(one, tmp_path / "run", progress=False)["epoch"] == 2


def test_max_tasks_trains_on_the_first_tasks_and_validates_on_the_whole_split(dataset, tmp_path):
    """A learning curve's point: the training records of the first tasks, the same val."""
    train_index = load_arrays(dataset, "train")["index"]
    cfg = TrainConfig(
        data=str(dataset), epochs=1, width=16, circle_width=8, batch_size=4, max_tasks=12
    )
    train(cfg, tmp_path / "run", progress=False)
    meta = json.loads((tmp_path / "run" / "checkpoint" / "model.json").read_text())
    assert meta["n_train"] == int(np.sum(train_index < 12)) < len(train_index)
    assert meta["n_val"] == len(load_arrays(dataset, "val")["index"])
    with pytest.raises(ValueError, match="max_tasks"):
        TrainConfig(max_tasks=-1)
