"""A task solver for the datagen tests: `TaskSolver`, but its worker crashes or hangs on one task.

The tests pass ``--task-solver datagen_faults:FaultySolver`` with this folder on PYTHONPATH
(spawned workers and Ray workers inherit the environment) and say what to do in
``DATAGEN_FAULT``: ``crash-once:INDEX:MARKER`` makes the worker exit abruptly on task INDEX
unless MARKER exists (it creates it first), ``hang:INDEX`` makes it sleep on INDEX. The
records are TaskSolver's, so the dataset's digest is the reference's.
"""

from __future__ import annotations

import os
import time
from typing import Any

from armtraj.datagen.records import TaskSolver

#: What to do, read by every worker process (unset: nothing).
FAULT_ENV = "DATAGEN_FAULT"
#: The option value that selects this solver.
SPEC = "datagen_faults:FaultySolver"


class FaultySolver(TaskSolver):
    """`TaskSolver` with the fault of ``DATAGEN_FAULT`` on its task."""

    def record(self, index: int) -> dict[str, Any]:
        """Crash or hang on the chosen task, else TaskSolver's record."""
        kind, _, rest = os.environ.get(FAULT_ENV, "").partition(":")
        target, _, marker = rest.partition(":")
        if target.isdigit() and int(target) == index:
            if kind == "crash-once" and marker and not os.path.exists(marker):
                with open(marker, "w") as f:
                    f.write("crashed\n")
                os._exit(17)
            if kind == "hang":
                time.sleep(10_000)
        return super().record(index)
