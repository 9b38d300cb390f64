"""JSON in and out, with one rule for numbers JSON cannot hold.

Non-finite floats (an infinite gap where there is no circle, NaN where nothing was measured)
are written as ``null``: standard JSON that every reader accepts, never ``Infinity`` or a
sentinel number. Readers treat ``null`` as "not defined".
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from armtraj.errors import InputError


def jsonable(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as lists and numbers, non-finite floats as None,
    tuples as lists and keys as strings."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value: Any, *, indent: int | None = None, canonical: bool = False) -> str:
    """JSON text of ``value`` under the rule above; ``canonical``: sorted keys, no spaces (the
    same value always gives the same text)."""
    if canonical:
        return json.dumps(jsonable(value), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return json.dumps(jsonable(value), indent=indent, allow_nan=False)


def write_json(path: str | Path, value: Any, *, indent: int | None = 2) -> Path:
    """Write ``value`` to ``path`` atomically (a temporary file renamed into place), creating
    its folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dumps(value, indent=indent) + "\n"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; files read like open()'s
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def append_jsonl(path: str | Path, value: Any) -> None:
    """Append one JSON line to ``path`` (results and metrics logs)."""
    with open(path, "a") as f:
        f.write(dumps(value) + "\n")


def read_json(path: str | Path, what: str = "JSON") -> Any:
    """The JSON value in ``path``; a missing file or bad syntax is an InputError naming ``what``
    and the path."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise InputError(f"{what} file {path}: {err.strerror}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{what} file {path}: invalid JSON ({err})") from None


def read_jsonl(path: str | Path) -> list[Any]:
    """Every JSON line of ``path`` (blank lines skipped; a torn last line, from a run that was
    killed while writing, is dropped)."""
    rows = []
    lines = Path(path).read_text().splitlines()
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if k != len(lines) - 1:
                raise InputError(f"{path}: line {k + 1} is not JSON") from None
    return rows
