"""Checkpoints as data: ``model.safetensors`` (weights and normalisation) + ``model.json``.

Never a pickled module: the JSON holds the network config, the parameterisation, the OCP grid
it was trained for and the armtraj/torch versions; loading rebuilds the module from them.
The network config includes ``heads`` (K); a model.json without it is a single-head model.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from armtraj import __version__
from armtraj.errors import InputError
from armtraj.io import read_json, write_json
from armtraj.models.network import NetConfig, TrajectoryNet
from armtraj.models.parameterisation import Parameterisation

WEIGHTS, META = "model.safetensors", "model.json"
FORMAT = "armtraj.model/1"


@dataclass
class LoadedModel:
    """A checkpoint rebuilt: the network (in eval mode), its parameterisation, its metadata."""

    net: TrajectoryNet
    param: Parameterisation
    meta: dict[str, Any]


def save_model(
    directory: str | Path, net: TrajectoryNet, param: Parameterisation, **meta: Any
) -> Path:
    """Write ``net`` and ``param`` (plus ``meta`` keys) into ``directory``; returns it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    save_file(state, directory / (WEIGHTS + ".tmp"))
    (directory / (WEIGHTS + ".tmp")).replace(directory / WEIGHTS)
    info = {
        "format": FORMAT,
        "net": net.cfg.to_dict(),
        "parameterisation": asdict(param),
        "armtraj_version": __version__,
        "torch_version": torch.__version__,
        **meta,
    }
    write_json(directory / META, info)
    return directory


def load_model(directory: str | Path) -> LoadedModel:
    """Rebuild a model from a run folder or checkpoint folder (one holding model.json)."""
    directory = Path(directory)
    if (directory / "checkpoint" / META).exists():
        directory = directory / "checkpoint"
    meta_path, weights_path = directory / META, directory / WEIGHTS
    if not meta_path.exists() or not weights_path.exists():
        raise InputError(f"model {directory}: no {META} and {WEIGHTS} there")
    meta = read_json(meta_path, "model")
    if meta.get("format") != FORMAT:
        raise InputError(f"model {directory}: format {meta.get('format')!r}, expected {FORMAT!r}")
    # Checkpoints written before multi-head networks have no "heads": they are K = 1.
    net_cfg = {"heads": 1, **meta["net"]}
    try:
        net = TrajectoryNet(NetConfig(**net_cfg))
    except (TypeError, ValueError) as err:
        raise InputError(f"model {directory}: bad network config {meta['net']!r}: {err}") from None
    net.load_state_dict(load_file(weights_path))
    net.eval()
    return LoadedModel(net, Parameterisation(**meta["parameterisation"]), meta)
