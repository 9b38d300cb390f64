"""Fixtures shared by several test files."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

#: A circle across link 1's sweep between start (q1 = 2.356) and goal (q1 = 0.8): link 1
#: cannot pass it, and the way round the other side goes through the robot's body.
WALLED = {
    "schema": "armtraj.problem/1",
    "arm": "hera",
    "start": [2.356, 0.0],
    "goal": [0.8, 0.0],
    "circles": [[0.07 * np.cos(1.6), 0.07 * np.sin(1.6), 0.04]],
    "body": "hera",
}


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """The tests' networks are tiny: one thread each, here and in the commands they run (on
    two cores, torch's two threads beside a busy second core made a 300-step fit 95 s, not 8)."""
    import torch

    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def nlp_in_the_vm():
    """The solver's NLP in CasADi's VM here and in the commands the tests run: its compiled
    library takes a core for a minute per structure (tests/test_codegen.py builds a small one)."""
    os.environ["ARMTRAJ_CODEGEN"] = "kernels"


@pytest.fixture
def walled() -> dict:
    """A task whose goal no collision-free path reaches (as a problem dict)."""
    return dict(WALLED)


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``armtraj ARGS`` in a fresh interpreter, output captured."""
    return subprocess.run(
        [sys.executable, "-m", "armtraj.cli", *args], cwd=cwd, capture_output=True, text=True
    )


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Callable[[int, int], Path]:
    """``make(n, shard_size)``: hera-reach tasks 0..n-1 of seed 5 solved by the real datagen
    job (one start), made once per session for each size."""
    made: dict[tuple[int, int], Path] = {}

    def make(n: int, shard_size: int) -> Path:
        if (n, shard_size) not in made:
            root = tmp_path_factory.mktemp("data")
            out = root / "tiny"
            res = run_cli(
                *("datagen", "--distribution", "hera-reach", "--n", str(n), "--seed", "5"),
                *("--out", str(out), "--workers", "1", "--starts", "1"),
                *("--shard-size", str(shard_size)),
                cwd=root,
            )
            assert res.returncode == 0, res.stderr
            made[n, shard_size] = out
        return made[n, shard_size]

    return make
