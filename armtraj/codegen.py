"""Compiled CasADi functions: C code generated, compiled once per machine and cached.

The planner's inner loop calls a handful of CasADi functions (collocation residual and
Jacobian, the fast check's simulation, the retimer's path dynamics) about ten times per plan.
CasADi's virtual machine runs them 3-5x slower than the C code CasADi generates for them, and
in a 10 ms budget that is milliseconds. `compiled` generates the C source, compiles it with
the system's C compiler into a shared library in a cache folder named by the source's hash,
and loads it; later processes find the library and load it at once. Functions are written
with ``map``/``mapaccum`` so the generated code loops instead of unrolling (a second to
compile, not a minute).

Without a C compiler (or with ``ARMTRAJ_CODEGEN=0``) the same function runs in CasADi's
virtual machine, expanded to scalar operations: the results are identical, only slower.
The cache lives in ``$ARMTRAJ_CACHE_DIR``, else ``$XDG_CACHE_HOME/armtraj``, else
``~/.cache/armtraj``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

#: Flags for the generated code: -O2 is ~2x faster than -O0 here and compiles in seconds.
CFLAGS = ("-O2", "-shared", "-fPIC")


def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` as compiled C where a compiler is available, else expanded for the VM."""
    compiler = _compiler()
    if compiler is not None:
        try:
            return ca.external(fn.name(), str(_library(fn, compiler)))
        except (OSError, RuntimeError, subprocess.CalledProcessError) as err:
            warnings.warn(
                f"armtraj: compiling {fn.name()} failed ({err}); using CasADi's VM",
                RuntimeWarning,
                stacklevel=2,
            )
    return fn.expand() if fn.is_a("MXFunction") else fn


def cache_dir() -> Path:
    """Where compiled kernels are cached: $ARMTRAJ_CACHE_DIR, else $XDG_CACHE_HOME/armtraj,
    else ~/.cache/armtraj."""
    if os.environ.get("ARMTRAJ_CACHE_DIR"):
        return Path(os.environ["ARMTRAJ_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "armtraj"


def _compiler() -> str | None:
    if os.environ.get("ARMTRAJ_CODEGEN", "1") == "0":
        return None
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def _library(fn: ca.Function, compiler: str) -> Path:
    """The shared library of ``fn``'s generated code, compiled on first use."""
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / f"{fn.name()}.c"
        generator = ca.CodeGenerator(source.name, {"with_header": False})
        generator.add(fn)
        generator.generate(f"{tmp}/")
        code = source.read_bytes()
    digest = hashlib.sha256(code + " ".join(CFLAGS).encode()).hexdigest()[:16]
    folder = cache_dir() / "codegen"
    library = folder / f"{fn.name()}-{digest}.so"
    if library.exists():
        return library
    folder.mkdir(parents=True, exist_ok=True)
    # Compile next to the target and rename: concurrent workers never load a partial file.
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        source = Path(tmp) / f"{fn.name()}.c"
        source.write_bytes(code)
        partial = Path(tmp) / library.name
        subprocess.run(
            [compiler, *CFLAGS, str(source), "-o", str(partial), "-lm"],
            check=True,
            capture_output=True,
        )
        os.replace(partial, library)
    return library


class BufferedFunction:
    """A CasADi function of dense inputs and outputs called with numpy arrays through its
    buffer interface: no DM conversions (converting a 12 x 900 output to numpy costs 0.4 ms,
    the compiled call itself 0.03 ms). Outputs are fresh arrays of CasADi's shapes. One set of
    buffers per instance: not for concurrent calls from several threads."""

    def __init__(self, fn: ca.Function):
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise ValueError(f"BufferedFunction: output {i} of {fn.name()} is sparse")
        self.fn = fn
        self._buffer, self._eval = fn.buffer()
        # flat C-contiguous buffers holding the column-major nonzeros CasADi reads and writes
        self._args = [np.zeros(fn.numel_in(i)) for i in range(fn.n_in())]
        self._res = [np.zeros(fn.numel_out(i)) for i in range(fn.n_out())]
        self._shapes = [fn.size_out(i) for i in range(fn.n_out())]
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buffer.set_res(i, memoryview(r))

    def __call__(self, *args):
        for buffer, value in zip(self._args, args, strict=True):
            buffer[:] = np.ravel(value, order="F")
        self._eval()
        out = [r.reshape(s, order="F").copy() for r, s in zip(self._res, self._shapes, strict=True)]
        return out[0] if len(out) == 1 else out
