"""The methods an evaluation compares, behind one registry.

A method is a factory ``make(options) -> runner``: it does its one-off work (build a solver,
load a checkpoint) and returns ``runner(problem) -> Trajectory``, the call whose wall time
the evaluation measures. PyTorch (the planner's network) and stable-baselines3 (the RL
baselines, an optional extra) load only when a factory that needs them is called.

Besides the built-in names, ``--methods`` accepts ``NAME=package.module:factory`` (or just
``package.module:factory``) so that any planner with that signature can be evaluated the
same way.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from armtraj.envs.baselines import (
    CONFIG_FILE,
    SHIPPED,
    load_policy,
    pd_policy,
    rollout,
    shipped_policy_dir,
)
from armtraj.ocp.exact import solve
from armtraj.planner.pipeline import PlannerConfig, load_planner
from armtraj.problem import Problem
from armtraj.trajectory import Trajectory

Runner = Callable[[Problem], Trajectory]
Factory = Callable[["MethodOptions"], Runner]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class MethodOptions:
    """What the method factories may need; the same object goes to every method of a run."""

    starts: int = 8  #: multi-start count of ``exact-multistart`` (the reference)
    model: str | None = None  #: planner checkpoint (run folder or file); None = shipped model
    rl_model: str | None = None  #: RL baseline run folder for ``rl``; None = shipped policy

    def __post_init__(self) -> None:
        if self.starts < 1:
            raise ValueError(f"starts: must be at least 1, got {self.starts}")

    def to_dict(self) -> dict:
        """The options as JSON values (the worker's job file, eval.json)."""
        return {"starts": self.starts, "model": self.model, "rl_model": self.rl_model}


def _exact(options: MethodOptions) -> Runner:
    return lambda problem: solve(problem, starts=1)


def _exact_multistart(options: MethodOptions) -> Runner:
    starts = options.starts
    return lambda problem: solve(problem, starts=starts)


def _planner(mode: str) -> Factory:
    def make(options: MethodOptions) -> Runner:
        # `raw` is the network alone: with the exact fallback it would only time the exact
        # solver, since a raw prediction does not meet the dynamics to the verifier's
        # tolerances. The other modes run as shipped, fallback included.
        planner = load_planner(options.model, PlannerConfig(fallback=mode != "raw"))
        return lambda problem: planner.plan(problem, mode=mode)

    make.__doc__ = f"The learned planner in mode {mode!r}."
    return make


def _rl(options: MethodOptions) -> Runner:
    policy = load_policy(options.rl_model or SHIPPED)  # once: the load is not the plan's time
    return lambda problem: rollout(policy, problem)


def _pd(options: MethodOptions) -> Runner:
    return lambda problem: rollout(pd_policy(problem), problem)


#: Built-in methods, in report order. Adding a method to the evaluation is one entry here.
BUILTIN: dict[str, Factory] = {
    "exact": _exact,
    "exact-multistart": _exact_multistart,
    "raw": _planner("raw"),
    "project": _planner("project"),
    "refine": _planner("refine"),
    "rl": _rl,
    "pd": _pd,
}

#: Libraries a built-in method needs, checked before anything runs (clear error, no traceback).
_REQUIRES = {
    "raw": "torch",
    "project": "torch",
    "refine": "torch",
    "rl": "stable_baselines3",
    "pd": "gymnasium",
}

#: The method whose t_f is the reference in the report, when it was run.
REFERENCE = "exact-multistart"
#: The method speed-ups are measured against.
BASELINE = "exact"


@dataclass(frozen=True)
class MethodSpec:
    """One method of an evaluation: its name (results key, folder name) and its factory."""

    name: str  #: name in results.jsonl and trajectories/<name>/
    target: str  #: built-in name or ``module:factory``

    def factory(self) -> Factory:
        """The method's factory: a built-in, or imported from ``module:factory``."""
        if self.target in BUILTIN:
            return BUILTIN[self.target]
        module_name, _, attr = self.target.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as err:
            raise ValueError(f"method {self.name}: cannot import {module_name!r} ({err})") from None
        try:
            return getattr(module, attr)
        except AttributeError:
            raise ValueError(f"method {self.name}: {module_name!r} has no {attr!r}") from None

    def to_dict(self) -> dict:
        """The spec as JSON values."""
        return {"name": self.name, "target": self.target}


def parse_methods(text: str) -> list[MethodSpec]:
    """``exact,refine,mine=pkg.mod:make`` -> specs; raises ValueError naming a bad entry."""
    specs: list[MethodSpec] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        if "=" in item:
            name, target = (s.strip() for s in item.split("=", 1))
        elif ":" in item:
            name, target = item.rsplit(":", 1)[1], item
        else:
            name = target = item
        if target not in BUILTIN and ":" not in target:
            raise ValueError(
                f"--methods: unknown method {item!r}; built-ins are {', '.join(BUILTIN)}, "
                "or give NAME=package.module:factory"
            )
        if not _NAME.match(name):
            raise ValueError(f"--methods: {name!r} is not a usable method name")
        if any(s.name == name for s in specs):
            raise ValueError(f"--methods: {name!r} is listed twice")
        specs.append(MethodSpec(name, target))
    if not specs:
        raise ValueError("--methods: no method given")
    return specs


def check_available(spec: MethodSpec, options: MethodOptions) -> None:
    """Raise ValueError if the method cannot run here (missing module, missing model)."""
    if spec.target == "rl":
        if options.rl_model is not None and not Path(options.rl_model).exists():
            raise ValueError(f"--rl-model: {options.rl_model} does not exist")
        if options.rl_model is None and not (shipped_policy_dir() / CONFIG_FILE).exists():
            raise ValueError("method rl: this installation ships no RL policy; pass --rl-model")
    planner = spec.target in ("raw", "project", "refine")
    if planner and options.model is not None and not Path(options.model).exists():
        raise ValueError(f"--model: {options.model} does not exist")
    module = _REQUIRES.get(spec.target)
    if module is not None:
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            raise ValueError(f"method {spec.name}: needs {module}, which is not installed here")
    if ":" in spec.target:
        spec.factory()
