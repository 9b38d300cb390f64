"""Compiled CasADi functions: C code generated, compiled once per machine and cached.

The planner's inner loop calls a handful of CasADi functions (collocation residual and
Jacobian, the fast check's simulation, the retimer's path dynamics) about ten times per plan.
CasADi's virtual machine runs them 3-5x slower than the C code CasADi generates for them, and
in a 10 ms budget that is milliseconds. `compiled` generates the C source, compiles it with
the system's C compiler into a shared library in a cache folder named by the source's hash,
and loads it; later processes find the library and load it at once. Functions are written
with ``map``/``mapaccum`` so the generated code loops instead of unrolling (a second to
compile, not a minute).

The exact solver's NLP (IPOPT's objective, constraints, Jacobian and Hessian) is megabytes of
straight-line code: compiling it takes about a minute, so `NlpBuild` does it in a background
process and the solver runs in CasADi's VM until the library is there (the same iterates,
about 1.7x slower per solve).

Without a C compiler (or with ``ARMTRAJ_CODEGEN=0``) the same functions run in CasADi's
virtual machine, expanded to scalar operations: the results are identical, only slower.
``ARMTRAJ_CODEGEN=kernels`` compiles the planner's kernels but not the solver's NLP.
The cache lives in ``$ARMTRAJ_CACHE_DIR``, else ``$XDG_CACHE_HOME/armtraj``, else
``~/.cache/armtraj``.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

#: Flags for the generated code: -O2 is ~2x faster than -O0 here and compiles in seconds.
CFLAGS = ("-O2", "-shared", "-fPIC")
#: Flags for the NLP's derivatives: -O1 runs them 2-4x faster than the VM and compiles the
#: 16-20 MB of C in one to two minutes; -O0 is no faster than the VM, -O2 twice the compile. No
#: fused multiply-adds (gcc's default where the CPU has them): the VM's results to the bit.
NLP_CFLAGS = ("-O1", "-ffp-contract=off", "-shared", "-fPIC")
#: NLPs whose C is larger stay in the VM: the body's rows inlined at every node made 33 MB,
#: which took gcc 6 GB and over 5 minutes (16-20 MB: 1.2-2 GB, 1-2 minutes).
NLP_MAX_C_BYTES = 24_000_000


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


def _compiler(scope: str = "kernels") -> str | None:
    """The C compiler, if ``scope`` ("kernels" or "nlp") is to be compiled."""
    setting = os.environ.get("ARMTRAJ_CODEGEN", "1")
    if setting == "0" or (scope == "nlp" and setting == "kernels"):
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
    library = cache_dir() / "codegen" / f"{fn.name()}-{digest}.so"
    if not library.exists():
        _compile(code, library, compiler, CFLAGS)
    return library


def _compile(code: bytes, library: Path, compiler: str, flags: tuple[str, ...]) -> None:
    """Compile C source into ``library``, next to it and renamed at the end: concurrent
    workers never load a partial file."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
        source = Path(tmp) / f"{library.stem}.c"
        source.write_bytes(code)
        partial = Path(tmp) / library.name
        subprocess.run(
            [compiler, *flags, str(source), "-o", str(partial), "-lm"],
            check=True,
            capture_output=True,
        )
        os.replace(partial, library)


class NlpBuild:
    """The compiled library of one NLP's IPOPT functions, built in a background process.

    ``nlp`` is a function of ``x, p`` to ``f, g``. The library is cached under the hash of the
    NLP's serialized expressions (and CasADi's version and the flags), so any change of the
    transcription builds a new one. A process that lacks the library starts a detached
    builder: it goes on if that process exits, it leaves the work to a builder of the same
    library already running (a file lock, dropped by the system if a builder dies), and one
    build at a time runs per cache folder (each takes a core and about a minute). Every
    later process loads the library at once; `ready` is a file check, cheap per solve."""

    def __init__(self, nlp: ca.Function):
        self.library: Path | None = None  #: where the library is or will be; None: never
        self._builder: subprocess.Popen | None = None
        compiler = _compiler("nlp")
        if compiler is None:
            return
        spec = nlp.serialize()
        key = f"{spec}{ca.__version__}{NLP_CFLAGS}{compiler}".encode()
        library = cache_dir() / "nlp" / f"nlp-{hashlib.sha256(key).hexdigest()[:16]}.so"
        self.library = library
        if library.exists() or self.failed():
            return
        library.parent.mkdir(parents=True, exist_ok=True)
        # a source of its own: two OCPs of one NLP in a process start two builders
        handle, name = tempfile.mkstemp(".casadi", f"{library.stem}-", library.parent)
        with os.fdopen(handle, "w") as f:
            f.write(spec)
        source = Path(name)
        self._builder = subprocess.Popen(
            [sys.executable, "-m", "armtraj.codegen", str(source), str(library), compiler],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )

    def ready(self) -> Path | None:
        """The library if it is built, else None."""
        if self.library is not None and self.library.exists():
            return self.library
        return None

    def failed(self) -> str | None:
        """Why the library is not built, if its build failed or declined (over
        `NLP_MAX_C_BYTES`): recorded beside it, not tried again until the record is removed."""
        try:
            return None if self.library is None else self.library.with_suffix(".failed").read_text()
        except FileNotFoundError:
            return None

    def wait(self, timeout_s: float = 900.0) -> Path | None:
        """The library once built (None if it cannot be, or not within ``timeout_s``)."""
        end = time.monotonic() + timeout_s
        while self.library is not None and time.monotonic() < end:
            if self.ready() or self.failed():
                break
            mine_done = self._builder is None or self._builder.poll() is not None
            if mine_done and not _held(_lock_of(self.library)):
                break  # no builder left: ours finished (or left it to one that did)
            time.sleep(0.2)
        return self.ready()


def _lock_of(library: Path) -> Path:
    return library.with_suffix(".lock")


def _held(lock: Path) -> bool:
    """Whether some process holds the file lock ``lock``."""
    try:
        with open(lock, "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return False  # closing the file releases it
    except BlockingIOError:
        return True


def _build_nlp(source: Path, library: Path, compiler: str) -> None:
    """The background build: generate the solver's functions' C code and compile it, unless
    another builder holds this library's lock; one build at a time per cache folder."""
    try:
        with open(_lock_of(library), "a") as lock, open(library.parent / "build.slot", "a") as slot:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return  # another process builds it
            fcntl.flock(slot, fcntl.LOCK_EX)
            if library.exists():
                return
            nlp = ca.Function.deserialize(source.read_text())
            solver = ca.nlpsol("armtraj_nlp", "ipopt", nlp)
            with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
                os.chdir(tmp)  # CasADi writes the file into the working folder
                solver.generate_dependencies("nlp.c", {"with_header": False})
                code = Path("nlp.c").read_bytes()
                os.chdir(library.parent)
            if len(code) > NLP_MAX_C_BYTES:
                size = f"{len(code) / 1e6:.0f} MB of C, over NLP_MAX_C_BYTES"
                library.with_suffix(".failed").write_text(f"not compiled: {size}; the VM solves")
                return
            _compile(code, library, compiler, NLP_CFLAGS)
    except (RuntimeError, subprocess.CalledProcessError) as err:  # CasADi's or gcc's: lasting
        detail = getattr(err, "stderr", b"") or b""
        library.with_suffix(".failed").write_text(f"{err}\n{detail.decode(errors='replace')}")
    except OSError:
        pass  # the file system's (a full disk, a removed cache): the next process tries again
    finally:
        source.unlink(missing_ok=True)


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


if __name__ == "__main__":  # the background NLP build of `NlpBuild`
    _build_nlp(Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3])
