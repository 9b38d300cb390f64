"""`armtraj train --data DIR --out RUN [--config FILE] [key=value ...]`."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import yaml

from armtraj.cli.common import EXIT_OK, print_json
from armtraj.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    """Add `train` to the subcommands."""
    p = sub.add_parser("train", help="train the trajectory network on a dataset")
    p.add_argument("--data", required=True, help="dataset folder (armtraj datagen output)")
    p.add_argument("--out", required=True, help="run folder (resumed if it exists)")
    p.add_argument("--config", help="YAML or JSON file with TrainConfig fields")
    p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. epochs=50 heads=4")
    p.set_defaults(handler=_train)


def _train(args: argparse.Namespace) -> int:
    from armtraj.train.loop import TrainConfig, train  # heavy: torch

    base: dict = {}
    if args.config:
        path = Path(args.config)
        if not path.exists():
            raise InputError(f"--config: {path} does not exist")
        base = yaml.safe_load(path.read_text()) or {}
        if not isinstance(base, dict):
            raise InputError(f"--config: {path} must hold a mapping")
    if not Path(args.data, "zarr.json").exists():
        raise InputError(f"--data: {args.data} is not a dataset folder")
    base["data"] = args.data
    try:
        cfg = TrainConfig.from_overrides(base, args.overrides)
        command = "armtraj " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        final = train(cfg, args.out, command=command)
    except ValueError as err:
        raise InputError(str(err)) from None
    print_json(final)
    return EXIT_OK
