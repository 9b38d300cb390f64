"""The learned planner: predict, project or refine, check, and fall back to the exact solver.

``plan(problem, mode)``:

0. **the line at the speed bound** (``project`` and ``refine``, `straight_at_bound`): where the
   straight joint-space line is free, it is first timed at the task's speed bound
   (`Retimer.speed_bound_guess`: speed gathered over the first interval, the slowest joint
   cruising just under its limit, shed over the last; most tasks are limited by speed
   alone), projected and checked. Where it passes, it is the answer in either mode, within
   0.05% of the bound and so of the exact optimum; the network is not asked.
1. **predict**: the network maps the task to trajectories on the OCP grid, one per head (one
   forward pass; heads ordered by the network's own score).
2. **raw** returns the best-scored head's prediction as it is (its t_f and torques).
   **project** plans several *hypotheses* (paths) and keeps the fastest that passes: every
   network head, the straight joint-space line where it is free, with a tool-speed limit
   the path that moves the tool straight (`tool_line_path`), optionally the shortest
   paths of a joint-space grid. Each path is fitted with a smooth spline, bent out of the
   circles it cuts (`armtraj.planner.path`) and retimed time-optimally within the torque,
   speed and tool-speed limits (`armtraj.planner.retime`), the straight line first; one
   timed within ``speed_bound_room`` of the task's speed bound (`speed_bound`: most tasks
   are limited by speed alone) ends the search, since no path is faster by more than that,
   and where its projection fails, every hypothesis is planned. A path the clearing cannot take
   out of a circle goes through it and is dropped (the grid's shortest path planned in its
   place where it promised to be faster, ``replace_uncleared``); then, in order of retimed t_f,
   made dynamically exact by a Gauss-Newton projection (minimum-norm steps onto the
   collocation equations and boundary conditions, t_f fixed, stretched where the check finds
   the speed above its limit between knots) and checked. A path whose projected knots cut
   the task's clearance is cleared again, farther out, and projected again
   (``margin_rounds``); the next hypothesis is projected while it could still be faster than
   the fastest that passed (`WORTH_PROJECTING`).
   **refine** starts from that projection, where it passed the check. Near the speed bound
   it first *squeezes* it: the same motion run faster, its speed margin taken back, projected
   and checked; that is the answer where it comes within `SQUEEZED_WITHIN` of the bound (the
   optimum of a task limited by speed alone). Otherwise it warm-starts the exact OCP (a
   solver built once per structure and reused) and runs at most ``refine_iterations`` IPOPT
   iterations; an iterate whose speed bulges over its limit between nodes is stretched and
   projected like a candidate. Its start is the fastest projection that passed, the
   projections of the paths optimised as in ``project`` mode among them
   (``refine_optimised``): IPOPT stays in its start's basin, and the optimiser can leave it.
   IPOPT first solves without the body's rows (`solve_body_lazily`); where that answer sinks
   into the body's clearance, its path is planned as a ``project`` hypothesis, and kept
   where it comes within `OUT_OF_BODY_WITHIN` of the sunk answer's t_f; only otherwise
   does IPOPT solve again, with the rows, starting from that plan (out of the body) where
   it passed the check, and from the sunk answer where not.
3. **check**: the fast checker (`armtraj.check.fastcheck`), stricter than the reference
   verifier, and the task's clearance at the knots (the margin the planner keeps, kept where
   the exact OCP keeps it, up to `MARGIN_SLACK`).
4. **fall back**: when no hypothesis passes the check, a free-space certificate
   (`armtraj.check.certificate`, 2-link arms, milliseconds) first tries to prove that no
   collision-free path exists (``status: infeasible``, ``method: certificate``); otherwise one
   more candidate is planned from the shortest path of a coarse joint-space grid (the
   rescue; in ``raw`` mode the network's paths are planned in ``project`` mode first), and
   if that fails too the exact multi-start solution replaces the candidate
   (``method: fallback-exact``), itself verified.

Every returned trajectory carries a `PlanRecord` (``plan``): its stages' wall times, who
answered, how many hypotheses were retimed and candidates checked, and which hypothesis won
(``source``: ``network:K``, ``straight``, ``tool-line``, ``grid`` or ``rescue``).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import BSpline

from armtraj.arm import Arm
from armtraj.check.certificate import CertifyConfig, proves_disconnected
from armtraj.check.fastcheck import FastChecker, FastReport
from armtraj.geometry import circle_gaps, keeps_clearance
from armtraj.ocp.exact import solve
from armtraj.ocp.homotopy import same_mode, signature
from armtraj.ocp.seeds import SeedConfig, grid_path, iter_seed_paths, path_guess, seed_paths
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.ocp.transcription import (
    MinTimeOCP,
    OCPSolution,
    resolve_with_body,
    sank_into_body,
    solve_body_lazily,
)
from armtraj.planner.path import (
    PathConfig,
    clear_path,
    fit_path,
    fit_paths,
    line_path,
    obstacle_gaps,
    tool_line_path,
)
from armtraj.planner.pathopt import PathOptConfig, PathOptimiser
from armtraj.planner.projection import Projector, knot_speed_ratios, stretched
from armtraj.planner.result import PlanRecord, Rejected
from armtraj.planner.retime import RetimeConfig, Retimer, Timing, speed_bound
from armtraj.problem import Problem
from armtraj.trajectory import Guess, Trajectory

MODES = ("raw", "project", "refine")
#: How `refine` uses the paths `project` optimises (`PlannerConfig.refine_optimised`).
REFINE_OPTIMISED = ("start", "after", "off")

#: IPOPT options for a start that is already feasible and near-optimal: a small barrier
#: parameter and bound pushes keep IPOPT from pushing the iterate back into the interior, and
#: a loose optimality tolerance (with a tight one on the constraints) stops it once the time
#: stops improving; the check judges the result. Measured on 30 hera-reach tasks from the
#: projected prediction: 9 iterations median instead of 25 (the exact solver's defaults),
#: t_f within 0.04% of the exact optimum at the median. Five acceptable iterations in a row,
#: not two: two stopped paper cases 2 and 4 at +0.42 and +0.51% (five: within 0.05%).
REFINE_IPOPT = {
    "mu_strategy": "monotone",
    "mu_init": 1e-5,
    "bound_push": 1e-8,
    "bound_frac": 1e-8,
    "slack_bound_push": 1e-8,
    "slack_bound_frac": 1e-8,
    "tol": 1e-5,
    "constr_viol_tol": 1e-8,
    "acceptable_tol": 1e-3,
    "acceptable_constr_viol_tol": 1e-8,
    "acceptable_iter": 5,
    # MUMPS's solves taken as they come, without IPOPT's residual test and iterative
    # refinement: the KKT solves are 80% of a refinement; alternated on seeds 0, 3 and 5 the
    # same iterations on all but a few, p95 8-9% lower, two answers 0.08 and 0.15% slower
    "fast_step_computation": "yes",
}


@dataclass(frozen=True)
class PlannerConfig:
    """How the planner turns a prediction into a checked trajectory."""

    #: IPOPT iteration cap in refine mode: 40 left one benchmark task of 170 at +9.4%
    refine_iterations: int = 80
    project_iterations: int = 8  #: Gauss-Newton steps in projection (fewer once converged)
    project_stretch: float = 1.001  #: t_f stretch before projection: margin on speed limits
    fallback_starts: int = 4  #: multi-start count of the exact fallback
    fallback: bool = True  #: fall back to the exact solver when the check fails
    #: before falling back, try to prove the task infeasible (None: never)
    certify: CertifyConfig | None = CertifyConfig()
    #: before falling back, plan once more from the shortest path on this joint-space grid
    #: (None: never)
    rescue: SeedConfig | None = SeedConfig(cells_2link=31)
    #: where the rescue's grid has no way that keeps the task's clearance (the planner's
    #: margin; the check proves the true geometry), the task is planned again with the
    #: clearance given way to these fractions of it in turn, and the answer says what it
    #: kept (`PlanRecord.clearance`); () never gives way: the exact solver decides
    give_way: tuple[float, ...] = (0.5, 0.25, 0.1, 0.0)
    #: network heads planned as hypotheses, best-scored first (None: every head of the model)
    heads: int | None = None
    #: the straight joint-space line as one more hypothesis where it is free: the optimum of
    #: most such tasks (speed-limited), at the cost of one retiming
    straight: bool = True
    #: where that line is free, it is first planned timed at the speed bound, before the
    #: network is asked (`Retimer.speed_bound_guess`: the optimum of a task limited by
    #: speed alone): where it passes the check it is the answer, in either mode
    straight_at_bound: bool = True
    #: with a tool-speed limit, the path along which the tool moves on a straight segment
    #: (2-link arms; `tool_line_path`) as one more hypothesis: where that limit binds, the
    #: fastest motion keeps the tool's path short, which the network (never trained with a
    #: tool limit) does not know
    tool_line: bool = True
    #: shortest paths of the rescue's joint-space grid planned as hypotheses too (about 10 ms
    #: for the grid: off by default, the rescue uses it when every hypothesis fails)
    grid_paths: int = 0
    #: a hypothesis whose path the clearing cannot take out of a circle (it goes through it:
    #: no such way exists) is not projected; where it promised to be faster than every clear
    #: one (`PROMISING`), the shortest path of the rescue's grid is planned in its place
    replace_uncleared: bool = True
    #: project mode: the modes (ways round the circles) whose fastest retimed path is
    #: optimised for its own timing (`PathOptimiser`), each then one more hypothesis: the
    #: network's paths are close to an optimum's, not at it, and what the projection loses is
    #: mostly the path's shape
    optimise_paths: int = 2
    #: refine mode, the optimised paths (IPOPT stays in its start's basin, the optimiser can
    #: leave it): "start", projected with the others before IPOPT, which starts from the
    #: fastest projection that passed; "after", IPOPT from the paths as predicted, and an
    #: optimised path's projection the answer where it is faster than IPOPT's; "off": only
    #: where no projection of the paths as predicted passed.
    #: "start" against "after", alternated on seeds 0, 3 and 5: p95 10-18% lower, mean
    #: 9-17%, 8 answers faster (up to 0.90%) and 12 slower (up to 0.85%), the sums of t_f
    #: within 0.04%
    refine_optimised: str = "start"
    pathopt: PathOptConfig = PathOptConfig()  #: the path optimiser's objective and budget
    #: hypotheses projected and checked at most, in order of their retimed t_f
    projections: int = 3
    #: a hypothesis retimed within this fraction of the task's speed bound (`speed_bound`)
    #: ends the search: no path is faster by more, so the hypotheses after it (the straight
    #: line first) are not timed and no path is optimised; where its projection fails the
    #: check, every hypothesis is planned (None: always every one)
    speed_bound_room: float | None = 0.003
    #: refine mode: local optima (modes) refined by IPOPT at most, the winner's and the next
    #: hypotheses' in other modes (a refinement cannot leave its start's mode); 1: other
    #: modes only through the optimised paths (`refine_optimised`): against 2 without
    #: them, alternated on seeds 0, 3 and 5, 35 answers faster, 3 slower (at most +0.56%),
    #: p95 21-29% lower
    refine_modes: int = 1
    prune_distance: float = 0.03  #: refine ignores circles this far (m) from the predicted path
    speed_rounds: int = 2  #: projection rounds that stretch t_f to bring speeds within limits
    #: before those: rounds that retime the path with its speed (torque) limits lowered where
    #: the projected knots, or the check between them, came out over them (where the
    #: projection clipped a torque): a stretch slows the whole motion, these only the
    #: stretch of path where it was over
    local_rounds: int = 3
    #: rounds of clearing again, farther out, a path whose projected knots cut the margin
    margin_rounds: int = 3
    #: path samples of the clearing in those rounds: the first clearing's samples missed
    #: the closest pass, so these are denser
    margin_samples: int = 256
    #: a first projection whose knots come inside the circles' margin, clear of the circles
    #: themselves and keeping the body's, goes on to the next margin round before its speed
    #: repairs (they are made again there); not once the body is in the rounds: seed-0 p95
    #: over the solved tasks 54.8 -> 46.7 ms, seed 3 58.2 -> 39.1 ms, the same gaps
    margin_first: bool = True
    #: wall-clock budget (s) of one plan call; the exact fallback gets what is left, and past
    #: it the answer is an honest failure that says so (None: no bound)
    time_budget_s: float | None = 10.0
    path: PathConfig = PathConfig()  #: the predicted path: spline fit and circle clearing
    retime: RetimeConfig = RetimeConfig()  #: time-optimal retiming of the predicted path

    def __post_init__(self) -> None:
        if self.refine_iterations < 1 or self.project_iterations < 0 or self.fallback_starts < 1:
            raise ValueError("PlannerConfig: iteration caps and fallback_starts must be positive")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError("PlannerConfig.time_budget_s: must be positive (or None)")
        if (self.heads is not None and self.heads < 1) or self.grid_paths < 0:
            raise ValueError("PlannerConfig: heads must be positive (or None), grid_paths >= 0")
        if self.optimise_paths < 0:
            raise ValueError("PlannerConfig.optimise_paths: must be >= 0")
        if self.refine_optimised not in REFINE_OPTIMISED:
            raise ValueError(f"PlannerConfig.refine_optimised: one of {REFINE_OPTIMISED}")
        if self.speed_bound_room is not None and not self.speed_bound_room >= 0:
            raise ValueError("PlannerConfig.speed_bound_room: must be >= 0 (or None)")
        if self.projections < 1 or self.refine_modes < 1:
            raise ValueError("PlannerConfig: projections and refine_modes must be at least 1")
        if self.margin_rounds < 0 or self.margin_samples < 2:
            raise ValueError("PlannerConfig: margin_rounds >= 0, margin_samples >= 2")
        if not all(0.0 <= f < 1.0 for f in self.give_way):
            raise ValueError("PlannerConfig.give_way: fractions of the clearance in [0, 1)")
        if not 1.0 <= self.project_stretch < 1.2:
            raise ValueError("PlannerConfig.project_stretch: must be in [1, 1.2)")


def shipped_model_path() -> Path:
    """The folder of the model shipped in the package."""
    return Path(str(resources.files("armtraj") / "shipped"))


class Planner:
    """A loaded model with its solvers and checkers, built once and reused for every task."""

    def __init__(self, model: str | Path | Any | None = None, config: PlannerConfig | None = None):
        from armtraj.models.checkpoint import LoadedModel, load_model
        from armtraj.models.network import NumpyNet

        self.config = config or PlannerConfig()
        if isinstance(model, LoadedModel):
            self.model = model
        else:
            self.model = load_model(shipped_model_path() if model is None else model)
        # In double precision a task's prediction does not depend on the batch it came in
        # (float32 rounds differently per batch size, and the circle clearing's choice of
        # samples can turn a 1e-7 difference into a different path).
        self.net = NumpyNet(self.model.net)
        self.param = self.model.param
        self.ocp_config = OCPConfig(N=self.param.N)
        self._ocps: dict[Structure, MinTimeOCP] = {}
        self._checkers: dict[Any, FastChecker] = {}
        self._projectors: dict[Any, Projector] = {}
        self._retimers: dict[Any, Retimer] = {}
        self._path_optimisers: dict[Any, PathOptimiser] = {}

    # -- building blocks, cached per structure ---------------------------------------------
    def _ocp(self, structure: Structure) -> MinTimeOCP:
        if structure not in self._ocps:
            # capped by iterations, not a deadline: without IPOPT's iteration callback
            self._ocps[structure] = MinTimeOCP(
                structure,
                self.ocp_config,
                stoppable=False,
                max_iter=self.config.refine_iterations,
                **REFINE_IPOPT,
            )
        return self._ocps[structure]

    def _checker(self, problem: Problem) -> FastChecker:
        key = _without_joint_limits(problem.arm)
        if key not in self._checkers:
            self._checkers[key] = FastChecker(problem.arm, self.param.N)
        return self._checkers[key]

    def _retimer(self, problem: Problem) -> Retimer:
        key = _without_joint_limits(problem.arm)
        if key not in self._retimers:
            self._retimers[key] = Retimer(problem.arm, self.config.retime)
        return self._retimers[key]

    def _path_optimiser(self, problem: Problem) -> PathOptimiser:
        arm = _without_joint_limits(problem.arm)  # the limits are the call's
        key = (arm, len(problem.circles), problem.body)
        if key not in self._path_optimisers:
            self._path_optimisers[key] = PathOptimiser(
                arm,
                len(problem.circles),
                problem.body,
                self.config.path.coefficients,
                self.config.pathopt,
                self.config.retime,
            )
        return self._path_optimisers[key]

    def _projector(self, problem: Problem) -> Projector:
        # The collocation equations depend on the arm alone: one projector serves every
        # circle count (built from whichever OCP of that arm comes first).
        key = _without_joint_limits(problem.arm)
        if key not in self._projectors:
            self._projectors[key] = Projector(self._ocp(Structure.of(problem)))
        return self._projectors[key]

    # -- stages -----------------------------------------------------------------------------
    def predict(self, problems: list[Problem]) -> list[Guess]:
        """Decoded network predictions for a batch of tasks (one forward pass): each task's
        best-scored head."""
        return [heads[0] for heads in self.predict_heads(problems)]

    def predict_heads(self, problems: list[Problem]) -> list[list[Guess]]:
        """Every head's decoded prediction per task, best-scored first (one forward pass)."""
        from armtraj.models.network import circle_features, task_features

        # The network pools over its circles with a mask (Deep Sets): any count fits once the
        # slots are as many as the most circles of the batch. Beyond the trained count the
        # prediction extrapolates; the check, the certificate and the fallback judge it.
        C = max([self.model.net.cfg.max_circles] + [len(p.circles) for p in problems])
        self._check_arms(problems)
        start = np.array([p.start for p in problems])
        goal = np.array([p.goal for p in problems])
        circles = np.zeros((len(problems), C, 3))
        mask = np.zeros((len(problems), C), bool)
        for i, p in enumerate(problems):
            circles[i, : len(p.circles)] = p.circles_array
            mask[i, : len(p.circles)] = True
        y, scores = self.net.predict_heads(
            task_features(start, goal), circle_features(circles), mask
        )
        keep = y.shape[1] if self.config.heads is None else min(self.config.heads, y.shape[1])
        return [
            [
                self.param.decode(
                    y[i, k],
                    p.start,
                    p.goal,
                    np.asarray(p.arm.velocity_limit),
                    np.asarray(p.arm.torque_limit),
                    p.arm.model,
                )
                for k in np.argsort(-scores[i], kind="stable")[:keep]
            ]
            for i, p in enumerate(problems)
        ]

    def _check_arms(self, problems: list[Problem]) -> None:
        n = self.param.n
        for p in problems:
            if p.arm.n != n:
                raise ValueError(f"the model is for {n}-joint arms, the task has {p.arm.n}")

    def plan(self, problem: Problem, mode: str = "refine") -> Trajectory:
        """Plan one task (see the module docstring for the stages)."""
        return self.plan_batch([problem], mode)[0]

    def plan_batch(self, problems: list[Problem], mode: str = "refine") -> list[Trajectory]:
        """Plan many tasks: one batched prediction, then each task's solve and check."""
        if mode not in MODES:
            raise ValueError(f"mode: one of {MODES}, got {mode!r}")
        self._check_arms(problems)  # before any plan: a task the model is not for is no task
        stages: list[dict[str, float]] = [{} for _ in problems]
        planned: list[Trajectory | None] = [None] * len(problems)
        free: list[bool | None] = [None] * len(problems)
        if mode != "raw" and self.config.straight:
            for i, p in enumerate(problems):
                free[i], planned[i] = self._at_speed_bound(p, mode, stages[i])
        rest = [i for i, t in enumerate(planned) if t is None]
        began = time.perf_counter()
        heads = self.predict_heads([problems[i] for i in rest]) if rest else []
        predict_each = (time.perf_counter() - began) / max(len(rest), 1)
        for i, h in zip(rest, heads, strict=True):
            stages[i]["predict_s"] = predict_each
            planned[i] = self._finish(problems[i], h, mode, stages[i], free[i])
        return planned

    def _at_speed_bound(
        self, problem: Problem, mode: str, stages: dict[str, float]
    ) -> tuple[bool, Trajectory | None]:
        """Whether the straight line is free, and where it is (and ``straight_at_bound``),
        the plan of the line timed at the speed bound (`Retimer.speed_bound_guess`),
        projected and checked; None where no such timing exists or it fails the check.

        Its projection overshoots the speed near the ends, most at the second-last knot,
        where the dynamics over the last interval are not those of a constant acceleration:
        those knots start lowered (`END_KNOTS_LOWERED`), and any knot still over the OCP's
        speed back-off is lowered by its excess and the line projected again (the time
        that loses is the excess times an interval, a fiftieth of the excess in t_f). Such
        a plan is within 0.05% of the bound, below which no exact optimum of the benchmark
        lies: refine mode has nothing for IPOPT to find."""
        t0 = time.perf_counter()
        free = _line_is_free(problem)
        stages["hypotheses_s"] = time.perf_counter() - t0
        if not (free and self.config.straight_at_bound):
            return free, None
        projector, retimer = self._projector(problem), self._retimer(problem)
        N, M = self.param.N, projector.ocp.M
        vmax = np.asarray(problem.arm.velocity_limit)
        scale = np.ones(N + 1)  # each knot's speed, a fraction of the cruise
        scale[[-2, -3]] -= END_KNOTS_LOWERED  # where the projection overshoots
        for correction in range(2):
            t0 = time.perf_counter()
            guess = retimer.speed_bound_guess(problem, N, M, SQUEEZE_SPEED, scale)
            stages["hypotheses_s"] += time.perf_counter() - t0
            if guess is None:
                return free, None  # not limited by the joints' speed alone
            t0 = time.perf_counter()
            projected, residual = projector.project(
                problem, guess, 1.0, self.config.project_iterations
            )
            stages["project_s"] = stages.get("project_s", 0.0) + time.perf_counter() - t0
            if residual > 1e-8:
                return free, None  # a torque clipped at its limit
            # the knots keep the exact OCP's back-off from the speed limits
            speeds = np.max(np.abs(projected.qd) / vmax, axis=1)
            over = speeds > 1 - self.ocp_config.speed_backoff
            if not np.any(over):
                break
            if correction == 1:
                return free, None
            scale[over] *= SQUEEZE_SPEED / speeds[over]
        method = "refined" if mode == "refine" else "projected"
        cand = _trajectory(projected, method, AT_BOUND)
        report = self._timed_check(problem, cand, stages)
        if not _passed(report):
            return free, None
        record = PlanRecord(mode, "candidate", stages, 1, report, source="straight", hypotheses=1)
        return free, _planned(_Candidate(cand, report, source="straight"), record)

    def _hypotheses(
        self, problem: Problem, heads: list[Guess], line_free: bool | None = None
    ) -> list[Hypothesis]:
        """The paths to plan: the network's heads, the straight line (where it is free:
        ``line_free`` where known), the grid's paths."""
        guesses = [(f"network:{k}", g) for k, g in enumerate(heads)]
        paths = fit_paths([g for _, g in guesses], self.config.path)
        out = [Hypothesis(s, p, g) for (s, g), p in zip(guesses, paths, strict=True)]
        out += self._grid_hypotheses(problem, self.config.grid_paths)
        if line_free is None:
            line_free = self.config.straight and _line_is_free(problem)
        if self.config.straight and line_free:
            line = line_path(problem.start, problem.goal, self.config.path)
            out.append(Hypothesis("straight", line))
        if problem.tool_speed_limit is not None and self.config.tool_line:
            path = tool_line_path(problem.arm, problem.start, problem.goal, self.config.path)
            if path is not None and problem.body is not None:
                path = self._bent_off_body(problem, path)
            if path is not None:
                out.append(Hypothesis("tool-line", path))
        return out

    def _bent_off_body(self, problem: Problem, path: BSpline) -> BSpline | None:
        """A path that skims the body (the tool's segment often does) bent out of it to the
        task's clearance, or None where that leaves it cutting the clearance at the
        clearing's samples (the planner's clearing bends paths out of circles only)."""
        arm, body, clearance, cfg = problem.arm, problem.body, problem.clearance, self.config.path
        path = clear_path(path, arm, np.zeros((0, 3)), clearance, cfg, body)
        q = path(np.linspace(0.0, 1.0, cfg.clear_samples))
        low = clearance - cfg.clear_tolerance
        return path if keeps_clearance(arm, q, np.zeros((0, 3)), body, low) else None

    def _grid_hypotheses(self, problem: Problem, count: int) -> list[Hypothesis]:
        """Up to ``count`` shortest paths of the rescue's joint-space grid (the straight line
        left out where it is a hypothesis already)."""
        if count < 1:
            return []
        seeds = self.config.rescue or SeedConfig()
        out: list[Hypothesis] = []
        for waypoints in itertools.islice(iter_seed_paths(problem, seeds), count + 1):
            if len(waypoints) > 2 or not self.config.straight:
                guess = path_guess(problem, waypoints, self.param.N, seeds)
                out.append(Hypothesis("grid", fit_path(guess, self.config.path), guess))
                if len(out) == count:
                    break  # the next path is not looked for
        return out

    def _cleared(self, problem: Problem, path: BSpline) -> BSpline:
        return clear_path(
            path, problem.arm, problem.circles_array, problem.clearance, self.config.path
        )

    def _cuts_a_circle(self, problem: Problem, path: BSpline) -> bool:
        """Whether a cleared path still goes through a circle at the clearing's samples."""
        if not problem.circles:
            return False
        q = path(np.linspace(0.0, 1.0, self.config.path.clear_samples))
        return bool(circle_gaps(problem.arm, q, problem.circles_array).min() < 0.0)

    def _finish(
        self,
        problem: Problem,
        heads: list[Guess],
        mode: str,
        stages: dict[str, float],
        line_free: bool | None = None,
    ) -> Trajectory:
        """Plan one task from its heads (``stages``: the times spent on it so far)."""
        if mode == "raw":
            first = self._candidate(problem, heads[0], mode, stages)
        else:
            t0 = time.perf_counter()
            hypotheses = self._hypotheses(problem, heads, line_free)
            stages["hypotheses_s"] = stages.get("hypotheses_s", 0.0) + time.perf_counter() - t0
            first = self._best_candidate(problem, hypotheses, mode, stages)
        tried = first.tried
        if first.passed or not self.config.fallback:
            answered = "candidate" if first.passed else "none"
            return _planned(
                first,
                PlanRecord(
                    mode,
                    answered,
                    stages,
                    tried,
                    first.report,
                    refine_rejected=first.refine_rejected,
                    source=first.source if first.passed else None,
                    hypotheses=first.hypotheses,
                ),
            )
        rejected = Rejected(first.trajectory.method, first.report)
        if self.config.certify is not None:
            # Before seconds of exact search: is there anything to find?
            t0 = time.perf_counter()
            proved = proves_disconnected(problem, self.config.certify)
            stages["certify_s"] = time.perf_counter() - t0
            if proved:
                record = PlanRecord(
                    mode,
                    "certificate",
                    stages,
                    tried,
                    rejected=rejected,
                    hypotheses=first.hypotheses,
                )
                return Trajectory.failure(
                    problem.arm.n,
                    "infeasible",
                    "certificate",
                    "proved: start and goal lie in different components of the collision-free "
                    "configuration space (armtraj.check.certificate)",
                    solve_time_s=record.total_s,
                    iterations=first.iterations,
                    plan=record,
                )
        iterations = first.iterations
        if self.config.rescue is not None:
            t0 = time.perf_counter()
            own: dict[str, float] = {}
            rescue, source, clearance = None, "rescue", None
            rescued_mode = "project" if mode == "raw" else mode
            if mode == "raw":
                # The prediction as it is seldom passes (its torques are not exact): the
                # network's paths planned in `project` mode first (milliseconds).
                rescue = self._best_candidate(
                    problem, self._hypotheses(problem, heads), "project", own
                )
                iterations += rescue.iterations
                tried += rescue.tried
                source = rescue.source
            if rescue is None or not rescue.passed:
                # The network's path goes the wrong way round: try the shortest free path
                # of a coarse joint-space grid instead (tens of milliseconds, not seconds).
                paths = seed_paths(problem, self.config.rescue, 1)
                if paths:
                    seed = path_guess(problem, paths[0], self.param.N, self.config.rescue)
                    rescue = self._candidate(problem, seed, rescued_mode, own)
                    iterations += rescue.iterations
                    tried += rescue.tried
                    source = "rescue"
            if (rescue is None or not rescue.passed) and self.config.give_way:
                given = self._given_way(problem, heads, rescued_mode, own)
                if given is not None:
                    rescue, clearance = given
                    iterations += rescue.iterations
                    tried += rescue.tried
                    source = rescue.source
            stages["rescue_s"] = time.perf_counter() - t0
            if rescue is not None and rescue.passed:
                record = PlanRecord(
                    mode,
                    "rescue",
                    stages,
                    tried,
                    rescue.report,
                    rejected,
                    own,
                    rescue.refine_rejected,
                    source=source,
                    hypotheses=first.hypotheses,
                    clearance=clearance,
                )
                return _planned(rescue, record, iterations)
        t0 = time.perf_counter()
        budget = self.config.time_budget_s
        left = None if budget is None else max(budget - sum(stages.values()), 1e-3)
        exact = solve(
            problem, starts=self.config.fallback_starts, config=self.ocp_config, time_budget_s=left
        )
        stages["fallback_s"] = time.perf_counter() - t0
        record = PlanRecord(
            mode, "fallback", stages, tried, rejected=rejected, hypotheses=first.hypotheses
        )
        return replace(
            exact,
            method="fallback-exact",
            iterations=exact.iterations + iterations,
            solve_time_s=record.total_s,
            plan=record,
        )

    def _given_way(
        self, problem: Problem, heads: list[Guess], mode: str, stages: dict[str, float]
    ) -> tuple[_Candidate, float] | None:
        """Where no way of the rescue's grid keeps the task's clearance, the best candidate
        that passes with the clearance given way (the largest of `give_way`'s fractions
        whose grid has a way: the network's paths and the grid's planned again), and the
        clearance it keeps at its knots. None where the grid has a way that keeps it (the
        exact solver's to find), or no fraction gives a candidate that passes."""
        cfg = self.config.rescue or SeedConfig()
        if grid_path(problem, cfg) is not None:
            return None
        for fraction in self.config.give_way:
            relaxed = replace(problem, clearance=fraction * problem.clearance)
            if relaxed.clearance >= problem.clearance:
                continue  # nothing given (a task without clearance)
            way = grid_path(relaxed, cfg)
            if way is None:
                continue
            guess = path_guess(relaxed, way, self.param.N, cfg)
            grid = Hypothesis("grid", fit_path(guess, self.config.path), guess)
            found = self._best_candidate(
                relaxed, self._hypotheses(relaxed, heads) + [grid], mode, stages
            )
            if found.passed:
                return found, relaxed.clearance
        return None

    def _candidate(
        self, problem: Problem, guess: Guess, mode: str, stages: dict[str, float]
    ) -> _Candidate:
        """The mode's candidate from one guess, with its check and its solver iterations."""
        if mode == "raw":
            cand = _trajectory(guess, "raw")
            return _Candidate(cand, self._timed_check(problem, cand, stages))
        hypothesis = Hypothesis("guess", fit_path(guess, self.config.path), guess)
        return self._best_candidate(problem, [hypothesis], mode, stages)

    def _best_candidate(
        self,
        problem: Problem,
        hypotheses: list[Hypothesis],
        mode: str,
        stages: dict[str, float],
        *,
        bounded: bool = True,
    ) -> _Candidate:
        """The mode's candidate from several hypotheses: each path fitted, cleared and
        retimed (the straight line first, and none after one timed near the speed bound,
        `speed_bound_room`, while ``bounded``); then, in order of retimed t_f, projected and
        checked (at most ``projections``) while the next could be faster than the fastest
        that passed; in refine mode the winner, where one passed, is refined (and the next in
        other modes, `_refined_other_modes`, up to ``refine_modes``), and the optimised paths
        are projected where faster (`_or_optimised`)."""
        t0 = time.perf_counter()
        retimer = self._retimer(problem)
        room = self.config.speed_bound_room
        near = -math.inf
        if bounded and room is not None:
            near = (1 + room) * speed_bound(problem, self.param.N)
        timed, through = [], []
        # the straight line first: where it is free it is most often as fast as any
        ordered = sorted(hypotheses, key=lambda h: h.source != "straight")
        for h in ordered:
            path = self._cleared(problem, h.path)
            item = (retimer.timing(problem, path), path, h)
            # a path the clearing left as it was clears every circle at its samples
            moved = path is not h.path or problem.clearance < self.config.path.clear_tolerance
            uncleared = (
                self.config.replace_uncleared and moved and self._cuts_a_circle(problem, path)
            )
            (through if uncleared else timed).append(item)
            if not uncleared and item[0] is not None and item[0].t_f <= near:
                break  # no path is faster by more than the room
        else:
            bounded = False  # none near the bound
        untimed = len(hypotheses) - len(timed) - len(through)
        if through and self.config.rescue is not None:
            # A path the clearing could not take out of a circle goes through it: no such
            # way exists, and its projection would fail. Where it promised to be faster
            # than every path that is clear, the grid's shortest path is planned instead.
            fastest = min((r.t_f for r, _, _ in timed if r is not None), default=math.inf)
            if any(r is not None and r.t_f * PROMISING < fastest for r, _, _ in through):
                for h in self._grid_hypotheses(problem, 1):
                    path = self._cleared(problem, h.path)
                    timed.append((retimer.timing(problem, path), path, h))
        retimed = len(timed) + len(through)
        timed = timed or through  # nothing else to plan: the network's own, as they are
        # The retimed t_f is what the projection keeps (up to its speed stretch): the order
        # of the final t_f. A path with no timing within the limits goes last, unretimed.
        timed.sort(key=lambda item: math.inf if item[0] is None else item[0].t_f)
        stages["retime_s"] = stages.get("retime_s", 0.0) + time.perf_counter() - t0
        start = mode == "refine" and self.config.refine_optimised == "start"
        optimised_first = mode == "project" or start
        if optimised_first and not bounded:
            timed = self._with_optimised_paths(problem, timed, stages)
        first: tuple[Guess, _Candidate] | None = None
        best: tuple[Guess, _Candidate] | None = None
        winner = 0  # best's place in ``timed``
        done: dict[int, tuple[Guess, _Candidate]] = {}  # the projected, by place in ``timed``
        for place, (timing, _, hyp) in enumerate(timed[: self.config.projections]):
            if best is not None and (
                timing is None or timing.t_f * WORTH_PROJECTING >= best[1].trajectory.t_f
            ):
                break  # a passed candidate is about as fast as this path can become
            if timing is None and hyp.guess is None:
                continue  # a path without a timing and no guess to project instead
            projected, found = done[place] = self._projected(problem, timed[place], retimed, stages)
            first = first or (projected, found)
            # Keeping the margin can slow a path down past the next one's retimed t_f: the
            # next is tried too, and the fastest that passes wins.
            if found.passed and (best is None or found.trajectory.t_f < best[1].trajectory.t_f):
                best, winner = (projected, found), place
        assert first is not None
        if best is None and untimed:
            # the path near the speed bound failed the check: every hypothesis planned
            again = self._best_candidate(problem, hypotheses, mode, stages, bounded=False)
            return replace(again, tried=again.tried + len(done))
        # none passed: go on from the most promising hypothesis
        projected, found = best or first
        found = replace(found, tried=len(done))
        if mode != "refine":
            return found
        if best is None:
            # None passed: IPOPT from a projection that fails the check failed on all 29
            # such refinements of the benchmark (27 at its iteration cap, 250-510 ms each);
            # the optimised paths (where not projected already), then the certificate, the
            # rescue and the fallback follow
            if bounded or optimised_first:
                return found
            return self._or_optimised(problem, timed, found, retimed, stages)
        squeezed = self._squeezed(problem, projected, found, stages)
        if squeezed is not None:
            return squeezed  # at the speed bound: nothing for IPOPT to find
        refined = self._refined(problem, projected, found, stages)
        predicted = [h.guess.t_f for h in hypotheses if h.source.startswith("network")]
        if self.config.refine_modes > 1 and refined.trajectory.t_f > SUSPECT * min(
            predicted, default=math.inf
        ):
            # slower than the network expected an optimum to be: other modes refined too
            refined = self._refined_other_modes(
                problem, timed, done, winner, refined, retimed, stages
            )
        if bounded or self.config.refine_optimised != "after":
            return refined
        return self._or_optimised(problem, timed, refined, retimed, stages)

    def _or_optimised(
        self,
        problem: Problem,
        timed: list[tuple[Timing | None, BSpline, Hypothesis]],
        answer: _Candidate,
        hypotheses: int,
        stages: dict[str, float],
    ) -> _Candidate:
        """Refine mode: ``answer`` or, where it passes and is faster, the projection of a
        path optimised for its own timing, as `project` mode plans it
        (`_with_optimised_paths` on the same ``timed`` hypotheses). IPOPT stays in its
        start's basin, and the optimiser can reach a faster one (paper case 2: 2.3% faster
        than IPOPT's answer), and refine's answer is then not slower than project's. An
        optimised path is projected only while its retimed t_f, stretched as the
        projection stretches it, is below the answer's (a projection keeps the retimed
        t_f, up to that stretch and its repairs)."""
        items = self._with_optimised_paths(problem, timed, stages)
        best, tried = answer, answer.tried
        for item in items:  # in order of retimed t_f
            timing, _, hyp = item
            if timing is None or (
                best.passed and timing.t_f * self.config.project_stretch >= best.trajectory.t_f
            ):
                break
            if not hyp.source.endswith("+optimised"):
                continue  # planned already
            _, found = self._projected(problem, item, hypotheses, stages)
            tried += 1
            if found.passed and (not best.passed or found.trajectory.t_f < best.trajectory.t_f):
                why = (
                    f"slower than the projection of {hyp.source}'s path"
                    if answer.passed
                    else "no projection of the paths as predicted passed the check"
                )
                best = replace(found, iterations=answer.iterations, refine_rejected=why)
        return replace(best, tried=tried)

    def _with_optimised_paths(
        self, problem: Problem, timed: list[tuple], stages: dict[str, float]
    ) -> list[tuple]:
        """``timed`` (timing, path, hypothesis items in order of retimed t_f) with the
        fastest paths of ``optimise_paths`` modes (`same_mode`, among the first
        ``projections``) optimised, cleared and retimed as hypotheses of their own (source
        ``"<source>+optimised"``) where that made them faster; in order again. A second path
        of a mode already optimised is left alone: it would end near the first (measured on
        the benchmark: the same gap p95 and max, 15-25% less time than the two fastest)."""
        if self.config.optimise_paths == 0:
            return timed
        t0 = time.perf_counter()
        optimiser = self._path_optimiser(problem)
        better, modes = [], []
        for timing, path, hyp in timed[: self.config.projections]:
            if timing is None or len(modes) >= self.config.optimise_paths:
                break  # (without a timing: the rest have none either)
            mode = self._mode(problem, path)
            if any(same_mode(*mode, *other) for other in modes):
                continue  # another path of a mode optimised already: it would end near it
            modes.append(mode)
            found = optimiser.optimise(problem, path)
            optimised, faster = self._cleared_and_timed(problem, found.path, path)
            if found.keeping is not None and (
                faster is None or faster.t_f > CLEARING_COST * found.duration
            ):
                # the clearing took back more than a little: the last iterate that kept
                # the clearance may be the faster path
                kept, kept_timing = self._cleared_and_timed(problem, found.keeping, path)
                if kept_timing is not None and (faster is None or kept_timing.t_f < faster.t_f):
                    optimised, faster = kept, kept_timing
            if faster is not None and faster.t_f < timing.t_f:
                hypothesis = Hypothesis(f"{hyp.source}+optimised", optimised, hyp.guess)
                better.append((faster, optimised, hypothesis))
        stages["optimise_s"] = stages.get("optimise_s", 0.0) + time.perf_counter() - t0
        return sorted(timed + better, key=lambda item: math.inf if item[0] is None else item[0].t_f)

    def _cleared_and_timed(
        self, problem: Problem, optimised: BSpline, start: BSpline
    ) -> tuple[BSpline, Timing | None]:
        """An optimised path cleared, and its timing (None where it is ``start`` or the
        clearing could not take it out of a circle)."""
        if optimised is start:
            return start, None  # nothing lower found: already cleared and timed
        cleared = self._cleared(problem, optimised)
        if self._cuts_a_circle(problem, cleared):
            return cleared, None
        return cleared, self._retimer(problem).timing(problem, cleared)

    def _mode(self, problem: Problem, path: BSpline) -> tuple[np.ndarray, tuple[int, ...]]:
        """A path's samples and homotopy signature, for `same_mode`."""
        q = path(np.linspace(0.0, 1.0, self.config.path.clear_samples))
        return q, signature(problem.arm, q, problem.circles_array)

    def _projected(
        self,
        problem: Problem,
        item: tuple[Timing | None, BSpline, Hypothesis],
        hypotheses: int,
        stages: dict[str, float],
    ) -> tuple[Guess, _Candidate]:
        """One timed hypothesis sampled, projected (keeping the margin) and checked: the
        projected guess and its candidate (the guess itself projected where the path has
        no timing)."""
        timing, path, hyp = item
        if timing is None:
            projected, cand, report = self._project(problem, hyp.guess, stages)
        else:
            t0 = time.perf_counter()
            retimed = timing.sample(self.param.N)  # only the timings projected
            stages["retime_s"] = stages.get("retime_s", 0.0) + time.perf_counter() - t0
            projected, cand, report = self._project_keeping_margin(problem, path, retimed, stages)
        return projected, _Candidate(cand, report, source=hyp.source, hypotheses=hypotheses)

    def _refined_other_modes(
        self,
        problem: Problem,
        timed: list[tuple[Timing | None, BSpline, Hypothesis]],
        done: dict[int, tuple[Guess, _Candidate]],
        winner: int,
        refined: _Candidate,
        hypotheses: int,
        stages: dict[str, float],
    ) -> _Candidate:
        """The refined winner, or the fastest refinement of the next hypotheses in other
        modes (`refine_modes`): a refinement stays in its start's local optimum, and the
        projections of two modes can be within a percent of each other while their optima
        are far apart. Hypotheses are taken in order of retimed t_f while within
        `REFINE_WORTH` of the projected ``winner`` (its place in ``timed``); a mode is told
        by `same_mode` on the cleared paths, before anything is projected. A hypothesis in
        the refined answer's mode counts as refined: IPOPT took the winner there, and from
        such a start it came back to the same optimum (22 of 22 on hera-reach seeds 0, 3 and
        5: 20 within 0.05%, none faster)."""
        cfg = self.config
        modes = [self._mode(problem, timed[winner][1])]
        answer = refined.trajectory.q
        reached = answer, signature(problem.arm, answer, problem.circles_array)
        fastest = done[winner][1].trajectory.t_f
        best, tried, iterations = refined, refined.tried, refined.iterations
        for place, item in enumerate(timed[: cfg.projections]):
            if len(modes) >= cfg.refine_modes:
                break
            if item[0] is None or item[0].t_f > REFINE_WORTH * fastest:
                break  # in order of t_f: the rest are slower still
            mode = self._mode(problem, item[1])
            if any(same_mode(*mode, *other) for other in modes):
                continue
            modes.append(mode)
            if same_mode(*mode, *reached):
                continue
            projected, found = done.get(place) or self._projected(problem, item, hypotheses, stages)
            tried += place not in done
            if not found.passed:
                continue
            other = self._refined(problem, projected, found, stages)
            tried += 1
            iterations += other.iterations
            if other.passed and (not best.passed or other.trajectory.t_f < best.trajectory.t_f):
                best = other
        return replace(best, tried=tried, iterations=iterations)

    def _squeezed(
        self, problem: Problem, projected: Guess, found: _Candidate, stages: dict[str, float]
    ) -> _Candidate | None:
        """Refine mode: a projection that passed near the speed bound run faster, to the
        optimum of a task limited by speed alone, without IPOPT; None where that does not
        come within `SQUEEZED_WITHIN` of the bound (IPOPT refines it then).

        The projection keeps its knots' speeds 0.1% under the limits and stretches t_f by
        0.1% more; the squeeze scales time so that the fastest interior knot (the ends'
        intervals gather and shed the speed, and bulge a little) comes to `SQUEEZE_SPEED`
        of its limit, projects and checks that; where the check finds the speed over, it
        does the same with every knot. The answer's t_f is then the bound's, up to the OCP's
        speed back-off, which it keeps too."""
        room = self.config.speed_bound_room
        bound = speed_bound(problem, self.param.N)
        if room is None or found.trajectory.t_f > (1 + room) * bound:
            return None  # not limited by speed alone: the squeeze cannot reach the bound
        vmax = np.asarray(problem.arm.velocity_limit)
        projector = self._projector(problem)
        tried = found.tried
        for knots in (slice(2, -2), slice(None)):
            ratio = float(np.max(np.abs(projected.qd[knots]) / vmax))
            if ratio >= SQUEEZE_SPEED:
                return None  # no margin to take back
            t0 = time.perf_counter()
            guess, residual = projector.project(
                problem, projected, ratio / SQUEEZE_SPEED, self.config.project_iterations
            )
            stages["project_s"] = stages.get("project_s", 0.0) + time.perf_counter() - t0
            if residual > 1e-8:
                return None  # a torque clipped at its limit: not limited by speed alone
            cand = _trajectory(guess, "refined", SQUEEZED)
            report = self._timed_check(problem, cand, stages)
            tried += 1
            within = guess.t_f <= (1 + self.ocp_config.speed_backoff + SQUEEZED_WITHIN) * bound
            if _passed(report) and within:
                return replace(found, trajectory=cand, report=report, tried=tried)
            if report is None or report.reason != "speed":
                return None
        return None

    def _refined(
        self, problem: Problem, projected: Guess, found: _Candidate, stages: dict[str, float]
    ) -> _Candidate:
        """IPOPT warm-started from a projection that passed the check; kept if it passes too
        and is not slower."""
        t0 = time.perf_counter()
        # Circles far from the path cannot become active in a few iterations: refine without
        # them (a smaller NLP); the check sees them all.
        near = _near_circles(problem, projected.q, self.config.prune_distance)
        lazy = self.ocp_config.lazy_body
        ocp, solution = solve_body_lazily(self._ocp, near, projected, lazy=lazy, resolve=False)
        stages["refine_s"] = stages.get("refine_s", 0.0) + time.perf_counter() - t0
        if sank_into_body(near, ocp, solution):
            close, found, start = self._out_of_body(problem, solution, found, stages)
            if close:
                return found
            t0 = time.perf_counter()
            # from the plan out of the body where it passed: a start that keeps the body's
            # clearance, not one inside it
            ocp, solution = resolve_with_body(self._ocp, near, solution, start)
            stages["refine_s"] += time.perf_counter() - t0
        refined = replace(solution.trajectory, method="refined")
        refined_report = self._timed_check(problem, refined, stages)
        ratio = _over_speed_only(refined_report)
        if ratio is not None:
            # IPOPT holds the speed limits (the joints', the tool's) at the collocation nodes,
            # and between them the speed can bulge over: stretched by the excess and
            # projected, like a candidate.
            t = solution.trajectory
            iterate = Guess(t.t_f, t.q, t.qd, t.tau, nodes=solution.nodes)
            refined = replace(
                _trajectory(self._within_speed(problem, iterate, ratio, stages), "refined"),
                message=f"{t.message}; stretched by the speed bound {ratio:.5f}",
                iterations=t.iterations,
            )
            refined_report = self._timed_check(problem, refined, stages)
        tried = found.tried + 1
        # Keep the projection when the refined iterate fails the check or is slower (an
        # iteration cap can end IPOPT anywhere).
        if _passed(refined_report) and refined.t_f <= found.trajectory.t_f:
            return replace(
                found,
                trajectory=refined,
                report=refined_report,
                iterations=refined.iterations,
                tried=tried,
            )
        why = refined.message if not _passed(refined_report) else "slower than the projection"
        if refined_report is not None and not refined_report.feasible:
            why = f"{refined.message}; the check rejects it: {refined_report.reason}"
        return replace(found, iterations=refined.iterations, tried=tried, refine_rejected=why)

    def _out_of_body(
        self, problem: Problem, sunk: OCPSolution, found: _Candidate, stages: dict[str, float]
    ) -> tuple[bool, _Candidate, Guess | None]:
        """Where IPOPT's answer without the body's rows sank into the body's clearance, its
        path planned as a `project` hypothesis (cleared, optimised with the body in the
        penalty, retimed, projected, checked). Returns whether that passed within
        `OUT_OF_BODY_WITHIN` of the sunk answer's t_f (the refinement ends there; otherwise
        the body's rows are solved for, from that plan where it passed), the faster of it
        and ``found`` (the projection refined, which passed) where it passed (``found``
        otherwise), and the plan where it passed (None otherwise).

        Within that factor it is about as close to the optimum with the body's rows, which
        can only slow the sunk answer down (the knots keep the clearance either way). IPOPT's
        second solve from inside the body took 20-70 iterations of small steps (18 of the
        benchmark's 170 refinements, most of refine's slow tail); from the plan, which keeps
        the body's clearance, it ends as fast or faster (seed-0 tasks 86 and 185: 0.70 and
        0.19% faster) in as many iterations or fewer."""
        t = sunk.trajectory
        guess = Guess(t.t_f, t.q, t.qd, t.tau)
        hypothesis = Hypothesis("refined", fit_path(guess, self.config.path), guess)
        planned = self._best_candidate(problem, [hypothesis], "project", stages)
        if not planned.passed:
            return False, found, None
        plan = planned.trajectory
        close = plan.t_f <= OUT_OF_BODY_WITHIN * t.t_f
        tried = found.tried + planned.tried
        start = Guess(plan.t_f, plan.q, plan.qd, plan.tau)
        if found.trajectory.t_f <= plan.t_f:
            why = "its answer without the body's rows cut the body's clearance"
            kept = replace(found, iterations=t.iterations, tried=tried, refine_rejected=why)
            return close, kept, start
        message = (
            f"{t.message}, without the body's rows: it cut the body's clearance, and its "
            "path was projected out of the body"
        )
        refined = replace(plan, method="refined", message=message)
        kept = replace(
            found, trajectory=refined, report=planned.report, iterations=t.iterations, tried=tried
        )
        return close, kept, start

    def _project_keeping_margin(
        self, problem: Problem, path: BSpline, retimed: Guess, stages: dict[str, float]
    ):
        """Projection and check of a retimed path, kept to the task's clearance at its knots.

        Where the projected knots come closer to a circle or the body than the clearance,
        the path is cleared again on denser samples (``margin_samples``: the first clearing's
        missed the closest pass), and in later rounds with each link's and obstacle's target
        raised by what the projection still took off; then retimed and projected
        (``margin_rounds`` times at most). With ``margin_first``, a round's first projection
        that only cuts the circles' margin goes on to the next round before its speed
        repairs. Returns what `_project` does."""
        arm, circles, body = problem.arm, problem.circles_array, problem.body
        C = len(problem.circles)
        target = np.full((arm.n, C + 1), problem.clearance)  # the circles', then the body's
        # the first clearing's samples missed the closest pass: denser ones, held to the
        # target itself; the body among the obstacles once a knot came too close to it (its
        # gaps cost a root search per sample: not where no knot is near it)
        dense = replace(
            self.config.path, clear_samples=self.config.margin_samples, clear_tolerance=0.0
        )
        with_body = False
        for round_ in range(self.config.margin_rounds + 1):
            first = self.config.margin_first and round_ < self.config.margin_rounds
            first = first and not with_body
            projected, cand, report = self._project(problem, retimed, stages, path, first)
            if report is None or report.reason != "clearance":
                break
            if round_ == self.config.margin_rounds:
                break
            t0 = time.perf_counter()
            gaps = obstacle_gaps(arm, cand.q, circles, body, below=problem.clearance)
            short = problem.clearance - gaps.min(axis=0)
            short = np.pad(short, ((0, 0), (0, C + 1 - short.shape[1])))  # no body: no column
            with_body = with_body or bool(np.any(short[:, C] > 0))
            if round_ > 0:
                # aimed a slack beyond: the projection's drift varies from round to round
                target = target + np.where(short > 0, short + MARGIN_SLACK, 0.0)
            obstacles = C + with_body
            cleared = clear_path(
                path, arm, circles, target[:, :obstacles], dense, body if with_body else None
            )
            again = self._retimer(problem).retime(problem, cleared, self.param.N)
            stages["retime_s"] = stages.get("retime_s", 0.0) + time.perf_counter() - t0
            if again is None:
                if report is MARGIN_CUT:  # the candidate as it is, repaired and checked
                    projected, cand, report = self._project(problem, retimed, stages, path)
                break
            path, retimed = cleared, again
        return projected, cand, report

    def _project(
        self,
        problem: Problem,
        retimed: Guess,
        stages: dict[str, float],
        path: BSpline | None = None,
        margin_first: bool = False,
    ):
        """Projection and check of a retimed guess (with one speed repair): the projected
        guess, its trajectory and the check's report; with ``margin_first``, `MARGIN_CUT`
        where the first projection only cuts the circles' margin at its knots
        (`_cuts_only_the_circles_margin`), before any repair.

        With the ``path`` it was retimed from, a projection whose knots, or the check's
        bound between them, come out over the speed limits, or that clips a torque, retimes
        the path slower around them (`local_rounds`) before anything stretches the whole
        motion in time."""
        cfg = self.config
        projector = self._projector(problem)
        tau_max = np.asarray(problem.arm.torque_limit)
        limits = None  # the path's own limits, lowered where the motion came out over them
        for round_ in range(cfg.local_rounds + 1):
            local = path is not None and round_ < cfg.local_rounds
            t1 = time.perf_counter()
            projected, residual = projector.project(
                problem, retimed, cfg.project_stretch, cfg.project_iterations
            )
            stages["project_s"] = stages.get("project_s", 0.0) + time.perf_counter() - t1
            if margin_first and round_ == 0:
                t1 = time.perf_counter()
                cut = _cuts_only_the_circles_margin(problem, projected.q)
                stages["check_s"] = stages.get("check_s", 0.0) + time.perf_counter() - t1
                if cut:
                    return projected, _trajectory(projected, "projected"), MARGIN_CUT
            slower = None
            if local and residual > 1e-8:
                # a torque clipped at its limit left the dynamics unmet: less torque around
                # the intervals where it was clipped
                clipped = np.max(np.abs(projected.tau) / tau_max, axis=1) >= 1 - 1e-9
                at_knots = np.append(clipped, False) | np.append(False, clipped)
                slower = self._slower_where_over(
                    problem, path, projected.q, limits, stages, torque=at_knots
                )
            elif local:
                slower = self._slower_where_over(
                    problem, path, projected.q, limits, stages,
                    speed=knot_speed_ratios(problem, projected),
                )  # fmt: skip
            if slower is None:
                t1 = time.perf_counter()
                projected = projector.within_limits(
                    problem, projected, residual, cfg.project_iterations, cfg.speed_rounds
                )
                stages["project_s"] += time.perf_counter() - t1
                cand = _trajectory(projected, "projected")
                report = self._timed_check(problem, cand, stages)
                if local and report is not None and report.reason == "speed":
                    # over between the knots: each knot takes its intervals' worst bound
                    over = report.interval_speed_ratio
                    ratio = np.maximum(np.append(over, 0.0), np.append(0.0, over))
                    slower = self._slower_where_over(
                        problem, path, projected.q, limits, stages, speed=ratio
                    )
            if slower is None:
                break
            retimed, limits = slower
        ratio = _over_speed_only(report)
        if ratio is not None:  # over between the knots still (the tool has no local round)
            projected = self._within_speed(problem, projected, ratio, stages)
            cand = _trajectory(projected, "projected")
            report = self._timed_check(problem, cand, stages)
        return projected, cand, report

    def _slower_where_over(
        self,
        problem: Problem,
        path: BSpline,
        knots: np.ndarray,
        limits: _PathLimits | None,
        stages: dict[str, float],
        speed: np.ndarray | None = None,
        torque: np.ndarray | None = None,
    ) -> tuple[Guess, _PathLimits] | None:
        """The path retimed with its ``limits`` (None: the arm's) lowered around each knot
        whose ``speed`` ratio to the limits is over `SPEED_ROOM` (by that knot's excess) or
        that ``torque`` marks (by `TORQUE_STEP`); and the lowered limits. None where no knot
        is over or no such timing exists. ``knots`` are the poses the ratios were measured
        at, in order along the path."""
        t0 = time.perf_counter()
        retimer = self._retimer(problem)
        limits = limits or _PathLimits.of_grid(retimer.config.grid)
        if speed is not None:
            over = speed > SPEED_ROOM
            factor = (SPEED_ROOM - 1e-3) / np.maximum(speed, SPEED_ROOM)
        else:
            over, factor = torque, np.full(len(knots), TORQUE_STEP)
        if not np.any(over):
            return None
        at = retimer.grid_positions(path, knots)
        lowered = limits.lowered(at, over, factor, torque=speed is None)
        again = retimer.retime(
            problem, path, self.param.N, speed_scale=lowered.speed, torque_scale=lowered.torque
        )
        stages["retime_s"] = stages.get("retime_s", 0.0) + time.perf_counter() - t0
        return None if again is None else (again, lowered)

    def _within_speed(
        self, problem: Problem, guess: Guess, ratio: float, stages: dict[str, float]
    ) -> Guess:
        """A trajectory whose speed rose above its limit between knots (by ``ratio``, the
        check's bound), stretched in time by the excess and projected again."""
        cfg = self.config
        began = time.perf_counter()
        projected = self._projector(problem).project_within_limits(
            problem,
            stretched(guess, ratio / (1 - 2e-3)),
            1.0,
            cfg.project_iterations,
            cfg.speed_rounds,
        )
        stages["project_s"] = stages.get("project_s", 0.0) + time.perf_counter() - began
        return projected

    def _timed_check(self, problem: Problem, cand: Trajectory, stages: dict[str, float]):
        """The fast check of a candidate (None for an empty one), and the task's clearance at
        its knots; the time adds to check_s."""
        began = time.perf_counter()
        report = self._checker(problem).check(problem, cand) if cand.n_intervals else None
        if report is not None and report.feasible and not _keeps_margin(problem, cand):
            report = replace(report, feasible=False, reason="clearance")
        stages["check_s"] = stages.get("check_s", 0.0) + time.perf_counter() - began
        return report


@dataclass(frozen=True)
class _PathLimits:
    """The speed and torque limits a path is retimed with, as fractions of the arm's, at the
    retiming grid's points (lowered where a projection of its timing came out over them)."""

    speed: np.ndarray
    torque: np.ndarray

    @classmethod
    def of_grid(cls, intervals: int) -> _PathLimits:
        return cls(np.ones(intervals + 1), np.ones(intervals + 1))

    def lowered(
        self, at: np.ndarray, over: np.ndarray, factor: np.ndarray, torque: bool
    ) -> _PathLimits:
        """The limits times ``factor[k]`` on the grid points between the neighbours of each
        knot k that is ``over`` (``at``: each knot's grid point), the speed's or the torque's."""
        was = self.torque if torque else self.speed
        new = was.copy()
        for k in np.flatnonzero(over):
            lo, hi = at[max(k - 1, 0)], at[min(k + 1, len(at) - 1)] + 1
            new[lo:hi] = np.minimum(new[lo:hi], was[at[k]] * factor[k])
        return replace(self, torque=new) if torque else replace(self, speed=new)


#: Knot speeds above this fraction of the limits are over (as for the projection's
#: stretch, `Projector.within_limits`); the local slow-down aims 0.1% below it.
SPEED_ROOM = 1 - 1e-3

#: Where a projection clipped a torque at its limit, the path's torque limits are lowered by
#: this factor around it (the projection's own remedy, a 1% stretch of the whole motion in
#: time, leaves about 2% of torque everywhere)
TORQUE_STEP = 0.98

#: Refine mode: a squeezed projection's fastest knot comes to this fraction of its speed
#: limit (the exact OCP holds 1 - 2e-4 at its nodes; the check proves it in between)
SQUEEZE_SPEED = 1 - 3e-4

#: What a squeezed answer says it is
SQUEEZED = "the projection squeezed to the speed bound, without IPOPT"

#: The line at the speed bound: the second-last and third-last knots' speed lowered by these
#: fractions of the cruise before the first projection, which overshoots there by 0.06-0.23%
#: (the dynamics over the last interval); it costs a fiftieth of their sum in t_f. On seed 0
#: 107 of 109 such lines then keep the speed back-off after one projection (2 of 109 without)
END_KNOTS_LOWERED = (0.005, 0.002)

#: What the straight line planned at the speed bound says it is (`Planner._at_speed_bound`)
AT_BOUND = "the straight line timed at the speed bound"

#: Refine mode: a squeezed projection is the answer where its t_f is within this fraction
#: of the speed bound, beyond the OCP's speed back-off: within it of the exact optimum,
#: which is no faster than that (the refine target's median gap, 0.05%)
SQUEEZED_WITHIN = 5e-4

#: An optimised path whose cleared timing is this factor slower than the optimiser's own
#: estimate of its timing was moved far by the clearing: its last iterate that kept the
#: clearance is timed too (paper case 2, a circle just beyond the stretched arm's reach)
CLEARING_COST = 1.01

#: A hypothesis that goes through a circle and whose retimed t_f is this factor faster than
#: every clear one's makes the planner try the grid's shortest path: a faster way round
#: may exist that the network did not find.
PROMISING = 1.1

#: After a candidate passed, the next hypothesis is projected only if its retimed t_f is this
#: factor faster (the projection keeps a retimed t_f to within its stretch; keeping the margin
#: can slow a path by more).
WORTH_PROJECTING = 1.01

#: Refine mode: other modes are refined where the refined winner is this factor slower
#: than the fastest of the network's predicted t_f (its median error is about 3%)
SUSPECT = 1.05

#: Refine mode: a hypothesis in another mode is refined too while its retimed t_f is
#: within this factor of the winner's projection (paper case 2: projections 1% apart,
#: their refinements 7%)
REFINE_WORTH = 1.1

#: Refine mode: where IPOPT's answer without the body's rows sank into the body, its path
#: projected out of the body is kept within this factor of its t_f (the sunk answer is
#: faster than any that keeps the body's rows). At 1.003, 9 of the benchmark's 18 such
#: tasks stopped there; at 1.01 IPOPT's second solve from inside the body found no answer
#: faster by more than 0.045% on seeds 0, 3 and 5 (alternated: refine p95 341 -> 278 ms on
#: seed 0, 305 -> 267 on seed 3); at 1.03 four seed-0 answers came out up to 2.2% slower
OUT_OF_BODY_WITHIN = 1.01

#: How far (m) under the task's clearance a candidate's knots may come: the clearing's own
#: tolerance (it leaves a path within 0.5 mm of the clearance as it is).
MARGIN_SLACK = 5e-4


#: What `Planner._project` says of a first projection that only cuts the circles' margin
#: (`PlannerConfig.margin_first`): a margin round's, not the check's (nothing was checked).
MARGIN_CUT = FastReport(False, "clearance", math.nan, None, None, math.nan, math.nan)


def _cuts_only_the_circles_margin(problem: Problem, q: np.ndarray) -> bool:
    """Whether knots ``q`` come inside the circles' margin while clear of the circles
    themselves and keeping the body's margin: what a margin round repairs by clearing the
    path farther out. (A knot inside a circle or the body's margin is left to the check
    after the speed repairs: measured, margin rounds there mostly bend a doomed path far.)"""
    if not problem.circles:
        return False
    level = problem.clearance - MARGIN_SLACK
    if not 0.0 <= float(circle_gaps(problem.arm, q, problem.circles_array).min()) < level:
        return False
    body = problem.body
    return body is None or keeps_clearance(problem.arm, q, np.zeros((0, 3)), body, level)


def _keeps_margin(problem: Problem, cand: Trajectory) -> bool:
    """Whether the candidate keeps the task's clearance, the margin the planner keeps, at its
    knots, where the exact OCP keeps it (the check proves the true geometry in between): a
    candidate that cuts the margin is not faster than the exact optimum, only less careful."""
    return keeps_clearance(
        problem.arm, cand.q, problem.circles_array, problem.body, problem.clearance - MARGIN_SLACK
    )


def _passed(report: FastReport | None) -> bool:
    return report is not None and report.feasible


def _over_speed_only(report: FastReport | None) -> float | None:
    """Where the check rejects a trajectory for its speed alone (the joints', the tool's or
    both), the ratio to stretch it by; None otherwise."""
    if report is None or not set(report.reason.split(", ")) <= {"speed", "tool speed"}:
        return None
    return max(report.speed_ratio, report.tool_speed_ratio or 0.0)


@dataclass(frozen=True)
class Hypothesis:
    """One path to plan: where it came from, the path, and the guess it was fitted to."""

    source: str  #: "network:K" (head K by score), "straight", "tool-line", "grid" or "guess"
    path: BSpline
    #: projected as it is where the path has no timing within the limits (None: dropped then)
    guess: Guess | None = None


@dataclass(frozen=True)
class _Candidate:
    """One candidate trajectory with its fast check and what it cost."""

    trajectory: Trajectory
    report: FastReport | None
    iterations: int = 0  #: solver iterations spent on it
    tried: int = 1  #: candidates built for it (projections, and refinement in refine mode)
    refine_rejected: str | None = None  #: why a refined iterate was not kept
    source: str | None = None  #: the hypothesis it came from
    hypotheses: int = 1  #: hypotheses retimed to find it

    @property
    def passed(self) -> bool:
        return _passed(self.report)


def _planned(cand: _Candidate, record: PlanRecord, iterations: int | None = None) -> Trajectory:
    """The candidate as the plan: status from the check, timings and the record attached.

    An ``ok`` plan is one the fast check passed; the message says what was accepted."""
    passed = cand.passed
    if passed:
        message = f"{cand.trajectory.method}: passed the fast check"
        if cand.trajectory.message in (SQUEEZED, AT_BOUND):
            message = f"{cand.trajectory.method}: {cand.trajectory.message}, passed the fast check"
        elif cand.trajectory.method == "refined":  # say which iterate was accepted
            message = f"refined: IPOPT's iterate ({cand.trajectory.message}) passed the fast check"
    elif cand.report is None:
        message = f"{cand.trajectory.method}: nothing to check ({cand.trajectory.message})"
    else:
        message = f"{cand.trajectory.method}: the fast check rejects it: {cand.report.reason}"
    if passed and record.clearance is not None:
        message += (
            f"; the clearance gave way to {1e3 * record.clearance:g} mm at the knots: no way "
            "of the rescue's joint-space grid keeps the task's"
        )
    return replace(
        cand.trajectory,
        status="ok" if passed else "failed",
        message=message,
        solve_time_s=record.total_s,
        iterations=cand.iterations if iterations is None else iterations,
        plan=record,
    )


def _line_is_free(problem: Problem, samples: int = 40) -> bool:
    """Whether the straight joint-space line from start to goal keeps the clearance (sampled):
    only then is it a hypothesis worth its retiming (clearing a blocked line costs a dozen
    Gauss-Newton steps, and the network's heads cover the ways round)."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    line = (1 - s) * np.asarray(problem.start) + s * np.asarray(problem.goal)
    return keeps_clearance(
        problem.arm, line, problem.circles_array, problem.body, problem.clearance
    )


def _near_circles(problem: Problem, q: np.ndarray, distance: float) -> Problem:
    """The problem with only the circles within ``distance`` of the arm along ``q``."""
    if not problem.circles:
        return problem
    gaps = circle_gaps(problem.arm, q, problem.circles_array).min(axis=(0, 1))
    keep = tuple(c for c, g in zip(problem.circles, gaps, strict=True) if g < distance)
    return problem if len(keep) == len(problem.circles) else replace(problem, circles=keep)


def _without_joint_limits(arm: Arm) -> Arm:
    """The arm as the planner's per-arm caches key it: the joint limits are each task's
    (and the arm itself where it has none: a copy costs more than the lookup)."""
    return arm if arm.joint_limits is None else replace(arm, joint_limits=None)


def _trajectory(guess: Guess, method: str, message: str = "") -> Trajectory:
    N = len(guess.tau)
    return Trajectory(
        t=np.linspace(0.0, guess.t_f, N + 1),
        q=guess.q,
        qd=guess.qd,
        tau=guess.tau,
        status="ok",
        method=method,
        message=message,
    )


def load_planner(model: str | Path | None = None, config: PlannerConfig | None = None) -> Planner:
    """A planner for ``model`` (a run or checkpoint folder; None: the shipped model)."""
    return Planner(model, config)


@lru_cache(maxsize=4)
def _cached_planner(model: str | None) -> Planner:
    # `plan(problem)` called in a loop must not reload the model or rebuild its solvers.
    return Planner(model)


def plan(
    problem: Problem, model: str | Path | Planner | None = None, mode: str = "refine"
) -> Trajectory:
    """Plan one task with the learned planner (``model=None``: the shipped model)."""
    planner = model if isinstance(model, Planner) else _cached_planner(_key(model))
    return planner.plan(problem, mode)


def plan_batch(
    problems: list[Problem], model: str | Path | Planner | None = None, mode: str = "refine"
) -> list[Trajectory]:
    """Plan many tasks with one batched prediction (model=None: the shipped model)."""
    planner = model if isinstance(model, Planner) else _cached_planner(_key(model))
    return planner.plan_batch(problems, mode)


def _key(model: str | Path | None) -> str | None:
    return None if model is None else str(Path(model).resolve())
