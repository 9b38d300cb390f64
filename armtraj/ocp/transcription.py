"""The exact minimum-time OCP, built once per problem structure and solved for many tasks.

Discretisation (chosen by measurement over RK4 multiple shooting and explicit midpoint):

- ``N = 50`` uniform intervals of length ``h = t_f / N`` with piecewise-constant torque:
  exactly what a robot executes and what the verifier simulates.
- Each interval is a 3-point Radau IIA collocation (order 5 at the knots) written in
  inverse-dynamics form ``H(q) qdd + C + G = tau``: no mass-matrix inverse, so the exact
  Hessian is cheap (about 8x cheaper per iteration than RK4 multiple shooting, with knot errors
  around 1e-7). Joint speeds and the tool speed are bounded at the knots *and* at every
  collocation point, with a small back-off, because a large constant torque makes the speed
  bulge between knots; ``solve`` verifies and tightens the back-off if it was not enough.
- Circles: a separating line per (interval, link, circle), parameterised by its normal's
  angle. It must keep the link's end points at both ends of the interval at least
  ``r + clearance`` away, so the convex hull of the two link poses is collision-free; the arm
  sweeps that hull up to an O(h^2) sagitta well inside the clearance. Exact and smooth, and a
  fast arm cannot jump over a small circle between two knots.
- Body: sample points along each link stay ``clearance`` above the profile where their x is
  in its range (the requirement falls off steeply outside, so it never binds there).

Start, goal, limits and joint limits enter as variable bounds, circles, clearance and the
tool-speed limit as parameters, so one built solver serves every task of its structure. Joint
limits are backed off by `OCPConfig.joint_backoff` (they hold at the nodes only, and the
verifier allows no excess). The bound on t_f follows the task's own time scale
(`time_bound`), and a solve can be given a wall-clock deadline, past which IPOPT is stopped
from its iteration callback.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from typing import Any

import casadi as ca
import numpy as np

from armtraj.arm import MOUNT_RADIUS, joint_positions_np
from armtraj.codegen import NlpBuild
from armtraj.geometry import Body, keeps_clearance
from armtraj.ocp.structure import OCPConfig, Structure
from armtraj.problem import Problem
from armtraj.trajectory import Guess, Trajectory

IPOPT_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
IPOPT_INFEASIBLE = {"Infeasible_Problem_Detected"}
#: IPOPT's status when the iteration callback asked it to stop (the deadline passed).
IPOPT_STOPPED = "User_Requested_Stop"
#: The bound on t_f is at least this many times the task's own lower bound on t_f.
TIME_BOUND_FACTOR = 5.0
#: ... and at least this many times the initial guess's t_f (a detour's own length).
GUESS_BOUND_FACTOR = 2.0


def time_bound(problem: Problem, config: OCPConfig, guess_t_f: float | None = None) -> float:
    """Upper bound on t_f for one task: ``config.t_max``, or more where the task is slow.

    A lower bound on the motion time is the slowest joint's distance at its speed limit, or
    the tool's straight-line distance at the tool-speed limit; the bound is
    `TIME_BOUND_FACTOR` times that, and `GUESS_BOUND_FACTOR` times the guess's t_f (a path
    round an obstacle is longer than the straight one), floored at ``config.t_max``. A slow
    limit thus means a long motion, not an infeasible NLP that IPOPT fights to its time limit.
    """
    start, goal = np.asarray(problem.start, float), np.asarray(problem.goal, float)
    arm = problem.arm
    lower = float(np.max(np.abs(goal - start) / np.asarray(arm.velocity_limit)))
    if problem.tool_speed_limit is not None:
        ends = joint_positions_np(arm, np.stack([start, goal]))[:, -1]
        lower = max(lower, float(np.linalg.norm(ends[1] - ends[0])) / problem.tool_speed_limit)
    bound = max(config.t_max, TIME_BOUND_FACTOR * lower)
    if guess_t_f is not None and math.isfinite(guess_t_f):
        bound = max(bound, GUESS_BOUND_FACTOR * guess_t_f)
    return bound


class _Deadline(ca.Callback):
    """IPOPT's iteration callback: asks it to stop once a wall-clock deadline has passed.

    One Python call per iteration (microseconds against an iteration's milliseconds); with no
    deadline set it never stops anything, so the iterates are those of a solver without it."""

    def __init__(self, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self.deadline: float | None = None
        self._sizes = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": n_p}
        self.construct("armtraj_deadline", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._sizes.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg):
        late = self.deadline is not None and time.perf_counter() > self.deadline
        return [1.0 if late else 0.0]


def soft_body_height(body: Body, x):
    """The body's height, continued by a steep drop outside its x range so it never binds there."""
    lo, hi = body.x_range
    xc = ca.fmin(ca.fmax(x, lo), hi)
    height = 0
    for c in body.poly:
        height = height * xc + c
    return height - 20.0 * (ca.fmax(x - hi, 0) + ca.fmax(lo - x, 0))


@dataclass(frozen=True)
class OCPSolution:
    """One solve: the trajectory, IPOPT's multipliers (to warm-start a re-solve), the states
    at every collocation node (to start a finer grid), and whether the deadline stopped it."""

    trajectory: Trajectory
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    nodes: np.ndarray | None = None  #: (K+1) x 2n
    timed_out: bool = False  #: IPOPT was stopped at the wall-clock deadline

    def warm_guess(self) -> Guess:
        """The solution as a guess for a warm re-solve of the same structure."""
        t = self.trajectory
        return Guess(t.t_f, t.q, t.qd, t.tau, self.lam_x, self.lam_g)


class MinTimeOCP:
    """The NLP for one structure, with an IPOPT solver built once and reused per task.

    ``stoppable``: whether `solve` takes a wall-clock ``deadline`` (IPOPT's iteration callback,
    a Python call per iteration: 80 us of a warm refinement's 2 ms iterations; the planner's
    refinements are capped by iterations instead). ``ipopt``: IPOPT's options."""

    def __init__(
        self,
        structure: Structure,
        config: OCPConfig | None = None,
        *,
        stoppable: bool = True,
        **ipopt: object,
    ):
        self.structure = structure
        self.config = config or OCPConfig()
        arm = structure.arm
        model = arm.model
        n, N, M, C = arm.n, self.config.N, self.config.substeps, structure.n_circles
        self.n, self.N, self.M, self.K = n, N, M, N * M
        tau_max = np.asarray(arm.torque_limit)

        self._node_fraction = np.asarray(ca.collocation_points(M, "radau"))
        #: residual of one interval's Radau collocation (the projection reuses it)
        self.collocation = self._radau_residual(model, tau_max)

        # --- decision variables: states at every collocation node, knots every M nodes ---
        K = N * M
        T = ca.SX.sym("T")
        X = ca.SX.sym("X", 2 * n, K + 1)
        U = ca.SX.sym("U", n, N)
        TH = ca.SX.sym("TH", n * C, N)
        P_circ = ca.SX.sym("circles", 3, C)
        P_clear = ca.SX.sym("clearance")
        P_tool = ca.SX.sym("tool_limit")
        params = [ca.vec(P_circ), P_clear] + ([P_tool] if structure.tool_limit else [])

        g = []
        self._g_kinds: list[tuple[str, int]] = []

        def add(expr, kind: str) -> None:
            g.append(ca.vec(expr))
            self._g_kinds.append((kind, expr.numel()))

        inner = [k * M + j for k in range(N) for j in range(1, M)]
        residual = self.collocation.map(N)(
            X[:, 0:K:M],
            X[:, inner] if inner else ca.SX(2 * n, 0),
            X[:, M::M],
            U,
            ca.repmat(T / N, 1, N),
        )
        add(residual, "dynamics")
        knots = X[:n, ::M]  # q at the N+1 knots

        # Circles: per interval, link and circle, a separating normal for both knot poses.
        if C:
            qa, qb = ca.SX.sym("qa", n), ca.SX.sym("qb", n)
            th = ca.SX.sym("th", n * C)
            circ = ca.SX.sym("c", 3, C)
            clear = ca.SX.sym("clear")
            pa, pb = model.joint_positions(qa), model.joint_positions(qb)
            rows = []
            for i in range(n):
                for j in range(C):
                    normal = ca.vertcat(ca.cos(th[i * C + j]), ca.sin(th[i * C + j]))
                    for pose in (pa, pb):
                        for end in (i, i + 1):
                            gap = ca.dot(normal, pose[:, end] - circ[:2, j]) - circ[2, j]
                            rows.append(gap - clear)
            sep = ca.Function("separation", [qa, qb, th, circ, clear], [ca.vertcat(*rows)])
            add(sep.map(N)(knots[:, :N], knots[:, 1:], TH, P_circ, P_clear), "nonneg")

        # Body: sample points on every link at every node (long intervals sweep far).
        if structure.body is not None:
            qa = ca.SX.sym("q", n)
            pose = model.joint_positions(qa)
            rows = []
            for i in range(n):
                a, b = pose[:, i], pose[:, i + 1]
                if i == 0:  # link 1 starts at the mount's edge
                    a = a + (b - a) * (MOUNT_RADIUS / arm.lengths[0])
                for s in np.linspace(0.0, 1.0, self.config.body_points):
                    pt = a + s * (b - a)
                    rows.append(pt[1] - soft_body_height(structure.body, pt[0]))
            # Called at each node, not inlined: its C (and its derivatives') once instead of
            # K + 1 times, 32 -> 20 MB for the NLP, small enough to compile (`NlpBuild`);
            # the same iterates, 1.5x slower in the VM, 2-3x faster compiled.
            opts = {"never_inline": True}
            above = ca.Function("above_body", [qa], [ca.vertcat(*rows)], opts)
            add(above.map(K + 1)(X[:n, :]) - P_clear, "nonneg")  # knots and inner nodes

        # Tool speed at every collocation node.
        if structure.tool_limit:
            xs = ca.SX.sym("x", 2 * n)
            v = model.tool_velocity(xs[:n], xs[n:])
            speed2 = ca.Function("tool_speed2", [xs], [ca.dot(v, v)])
            # Relative to the limit: IPOPT's feasibility tolerance then means the same for
            # a limit of 1 m/s and of 1 um/s.
            add(speed2.map(K + 1)(X) / P_tool**2 - 1, "nonpos")

        # Node-major layout: each node's state, each interval's torque, contiguous.
        w = ca.vertcat(T, ca.vec(X), ca.vec(U), ca.vec(TH))
        objective = T + self.config.torque_weight * ca.sumsqr(U) / (n * N)
        nlp = {"x": w, "f": objective, "g": ca.vertcat(*g), "p": ca.vertcat(*params)}
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": self.config.max_iter,
            "ipopt.tol": self.config.tol,
            "ipopt.max_cpu_time": self.config.max_cpu_time,
            "ipopt.mu_strategy": "adaptive",
            # MUMPS's AMD ordering: the same iterates as its automatic choice on the banded
            # KKT system, 15% less time per iteration
            "ipopt.mumps_pivot_order": 0,
            "error_on_fail": False,
        }
        opts.update({f"ipopt.{k}": v for k, v in ipopt.items()})
        self.n_w = w.numel()
        self.n_g = sum(size for _, size in self._g_kinds)
        self._n_theta = TH.numel()
        self._deadline = _Deadline(self.n_w, self.n_g, nlp["p"].numel()) if stoppable else None
        if self._deadline is not None:
            opts["iteration_callback"] = self._deadline
        self._nlp, self._solver_options = nlp, opts
        self._compiled_solver: ca.Function | None = None

    def _radau_residual(self, model, tau_max: np.ndarray) -> ca.Function:
        """Radau IIA collocation of one interval in inverse-dynamics form (no mass-matrix solve).

        Nodes: the interval's start x0, its inner collocation states and its end x1 (the last
        Radau point). At each collocation point j, with D the Lagrange derivative matrix,
        sum_r D[r, j] q_r = h qd_j and H(q_j) sum_r D[r, j] qd_r = h (tau - C(q_j, qd_j) - G(q_j)).
        """
        n, d = self.n, self.M
        tau_grid = np.append(0.0, ca.collocation_points(d, "radau"))
        D = np.zeros((d + 1, d + 1))  # D[r, j] = derivative of basis r at point j
        for r in range(d + 1):
            basis = np.poly1d([1.0])
            for m in range(d + 1):
                if m != r:
                    basis *= np.poly1d([1.0, -tau_grid[m]]) / (tau_grid[r] - tau_grid[m])
            D[r] = np.polyder(basis)(tau_grid)
        x0 = ca.SX.sym("x0", 2 * n)
        z = ca.SX.sym("z", 2 * n, d - 1)
        x1 = ca.SX.sym("x1", 2 * n)
        u = ca.SX.sym("u", n)
        h = ca.SX.sym("h")
        nodes = ca.horzcat(x0, z, x1)
        tau = u * tau_max
        rows = []
        for j in range(1, d + 1):
            slope = sum(D[r, j] * nodes[:, r] for r in range(d + 1))
            qj, qdj = nodes[:n, j], nodes[n:, j]
            rows.append(slope[:n] - h * qdj)
            bias = model.coriolis(qj, qdj) + model.gravity(qj)
            rows.append(model.mass_matrix(qj) @ slope[n:] - h * (tau - bias))
        return ca.Function("radau", [x0, z, x1, u, h], [ca.vertcat(*rows)])

    @property
    def solver(self) -> ca.Function:
        """The IPOPT solver, built on first use: on the compiled NLP once its library is built
        (`codegen.NlpBuild`: a minute in a background process, once per machine), in CasADi's
        VM until then (a second to build; the same iterates, about 1.7x slower). The
        planner's projection uses this OCP's collocation equations without ever solving it."""
        if self._compiled_solver is None:
            library = self._nlp_build.ready()
            if library is not None:
                try:
                    self._compiled_solver = ca.nlpsol(
                        "armtraj_ocp", "ipopt", str(library), self._solver_options
                    )
                except RuntimeError as err:  # a library that does not load: the VM, said once
                    self._nlp_build.library = None
                    message = f"armtraj: {library} does not load ({err}); using CasADi's VM"
                    warnings.warn(message, RuntimeWarning, stacklevel=2)
        return self._vm_solver if self._compiled_solver is None else self._compiled_solver

    def wait_compiled(self, timeout_s: float = 900.0) -> bool:
        """Block until the compiled NLP is in use (benchmarks time it, not the build);
        False if it cannot be built here (no compiler, ``ARMTRAJ_CODEGEN``) or in time."""
        self._nlp_build.wait(timeout_s)
        return self.solver is self._compiled_solver

    @cached_property
    def _nlp_build(self) -> NlpBuild:
        nlp = self._nlp
        io = [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]
        return NlpBuild(ca.Function("nlp", *io, ["x", "p"], ["f", "g"]))

    @cached_property
    def _vm_solver(self) -> ca.Function:
        return ca.nlpsol("armtraj_ocp", "ipopt", self._nlp, self._solver_options)

    # ------------------------------------------------------------------------------------
    def pack(self, t_f: float, x_nodes: np.ndarray, u: np.ndarray, theta: np.ndarray):
        """Decision vector from t_f, node states (K+1) x 2n, scaled torques N x n, normals."""
        return np.concatenate([[t_f], x_nodes.ravel(), u.ravel(), theta.T.ravel()])

    def unpack(self, w: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """t_f, node states (K+1) x 2n and scaled torques N x n from a decision vector."""
        n, N, K = self.n, self.N, self.K
        w = np.asarray(w, float).ravel()
        nx = 2 * n * (K + 1)
        return (
            float(w[0]),
            w[1 : 1 + nx].reshape(K + 1, 2 * n),
            w[1 + nx : 1 + nx + n * N].reshape(N, n),
        )

    def nodes_of(self, guess: Guess) -> np.ndarray:
        """The guess's node states: its own where it has them, else interpolated knots."""
        if guess.nodes is not None and guess.nodes.shape == (self.K + 1, 2 * self.n):
            return np.array(guess.nodes, float)
        return self.nodes_from_knots(guess.q, guess.qd)

    def nodes_from_knots(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Linear interpolation of knot states onto the collocation nodes."""
        x = np.concatenate([q, qd], axis=1)
        s_knot = np.arange(self.N + 1, dtype=float)
        s_node = np.concatenate([[0.0], (np.arange(self.N)[:, None] + self._node_fraction).ravel()])
        return np.stack([np.interp(s_node, s_knot, x[:, i]) for i in range(x.shape[1])], 1)

    def resampled(self, solution: OCPSolution) -> Guess:
        """A guess on this grid from a solution on a coarser one (its N divides this N, same
        substeps): the same piecewise-constant torques and t_f, the states from each coarse
        interval's collocation polynomial at the fine nodes (no multipliers)."""
        traj, nodes = solution.trajectory, solution.nodes
        coarse, M, n = traj.n_intervals, self.M, self.n
        if nodes is None or coarse < 1 or self.N % coarse or nodes.shape != (coarse * M + 1, 2 * n):
            raise ValueError(f"resampled: needs node states of a grid whose N divides {self.N}")
        r = self.N // coarse
        grid = np.append(0.0, self._node_fraction)  # local times of an interval's nodes
        local = ((np.arange(r)[:, None] + grid[None, 1:]) / r).ravel()  # fine nodes, one interval
        basis = np.ones((len(local), M + 1))
        for j in range(M + 1):
            for m in range(M + 1):
                if m != j:
                    basis[:, j] *= (local - grid[m]) / (grid[j] - grid[m])
        blocks = nodes[: coarse * M].reshape(coarse, M, 2 * n)
        ends = nodes[M::M][:, None]  # each interval's end node (the last Radau point)
        per = np.concatenate([blocks, ends], axis=1)  # (coarse, M+1, 2n)
        fine = np.einsum("pj,kjs->kps", basis, per).reshape(-1, 2 * n)
        fine = np.concatenate([nodes[:1], fine])
        knots = fine[::M]
        tau = np.repeat(np.asarray(traj.tau), r, axis=0)
        return Guess(traj.t_f, knots[:, :n], knots[:, n:], tau, nodes=fine)

    def bounds(
        self,
        problem: Problem,
        speed_backoff: float | None = None,
        *,
        joint_backoff: float | None = None,
        t_max: float | None = None,
    ):
        """Variable and constraint bounds and parameter vector for one task.

        ``speed_backoff`` (relative) and ``joint_backoff`` (rad) default to the config's;
        ``t_max``, the bound on t_f, to `time_bound`."""
        arm, n, K = problem.arm, self.n, self.K
        cfg = self.config
        backoff = cfg.speed_backoff if speed_backoff is None else speed_backoff
        vmax = np.asarray(arm.velocity_limit) * (1 - backoff)
        t_max = time_bound(problem, cfg) if t_max is None else t_max
        inf = np.inf
        if arm.joint_limits is not None:
            qlo, qhi = np.asarray(arm.joint_limits, float).T
            margin = cfg.joint_backoff if joint_backoff is None else joint_backoff
            margin = np.minimum(margin, 0.25 * (qhi - qlo))
            qlo, qhi = qlo + margin, qhi - margin
        else:
            qlo, qhi = np.full(n, -inf), np.full(n, inf)
        x_lb = np.tile(np.concatenate([qlo, -vmax]), (K + 1, 1))
        x_ub = np.tile(np.concatenate([qhi, vmax]), (K + 1, 1))
        rest = np.zeros(n)
        # A goal on a joint limit is aimed at from just inside it (well within the goal
        # tolerance): at the limit itself the simulation's last digits would cross it.
        goal = np.clip(np.asarray(problem.goal, float), qlo, qhi)
        x_lb[0] = x_ub[0] = np.concatenate([problem.start, rest])
        x_lb[-1] = x_ub[-1] = np.concatenate([goal, rest])
        theta = np.full((self._n_theta // self.N, self.N), inf)
        ones = np.ones((self.N, n))
        lbx = self.pack(1e-3, x_lb, -ones, -theta)
        ubx = self.pack(t_max, x_ub, ones, theta)

        lbg, ubg = [], []
        for kind, size in self._g_kinds:
            lo, hi = {"dynamics": (0, 0), "nonneg": (0, inf), "nonpos": (-inf, 0)}[kind]
            lbg.append(np.full(size, lo, float))
            ubg.append(np.full(size, hi, float))
        params = [problem.circles_array.ravel(), [problem.clearance]]
        if self.structure.tool_limit:
            params.append([problem.tool_speed_limit])
        return lbx, ubx, np.concatenate(lbg), np.concatenate(ubg), np.concatenate(params)

    def theta_guess(self, problem: Problem, q: np.ndarray) -> np.ndarray:
        """Separating normals pointing from each circle to the link's nearest point."""
        C = len(problem.circles)
        if not C:
            return np.zeros((0, self.N))
        p = joint_positions_np(problem.arm, q)  # (N+1, n+1, 2)
        mid = 0.5 * (p[:-1] + p[1:])  # per interval average pose
        theta = np.zeros((self.n * C, self.N))
        circles = problem.circles_array
        for i in range(self.n):
            a, b = mid[:, i], mid[:, i + 1]
            for j in range(C):
                c = circles[j, :2]
                ab = b - a
                lam = np.clip(((c - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
                d = a + lam[:, None] * ab - c
                theta[i * C + j] = np.arctan2(d[:, 1], d[:, 0])
        return theta

    def solve(
        self,
        problem: Problem,
        guess: Guess,
        *,
        speed_backoff: float | None = None,
        joint_backoff: float | None = None,
        deadline: float | None = None,
    ) -> OCPSolution:
        """Solve one task from one initial guess; never raises for solver failures.

        ``deadline`` is a `time.perf_counter` time past which IPOPT is stopped (the result is
        then ``failed`` with ``timed_out`` set); the bound on t_f is `time_bound`."""
        t_max = time_bound(problem, self.config, guess.t_f)
        lbx, ubx, lbg, ubg, p = self.bounds(
            problem, speed_backoff, joint_backoff=joint_backoff, t_max=t_max
        )
        u0 = np.clip(guess.tau / np.asarray(problem.arm.torque_limit), -1, 1)
        x0 = self.nodes_of(guess)
        w0 = self.pack(guess.t_f, x0, u0, self.theta_guess(problem, guess.q))
        args = {"x0": np.clip(w0, lbx, ubx), "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": p}
        # Multipliers of another structure (the same task with or without its body's rows)
        # do not fit: the primal guess alone then.
        if guess.lam_x is not None and len(guess.lam_x) == self.n_w:
            args["lam_x0"] = guess.lam_x
        if guess.lam_g is not None and len(guess.lam_g) == self.n_g:
            args["lam_g0"] = guess.lam_g
        if deadline is not None and self._deadline is None:
            raise ValueError("MinTimeOCP.solve: a deadline needs an OCP built stoppable=True")
        solver = self.solver  # one solver for the call and its stats
        started = time.perf_counter()
        if self._deadline is not None:
            self._deadline.deadline = deadline
        try:
            sol = solver(**args)
        except RuntimeError as err:  # evaluation errors (NaN) end as a recorded failure
            failure = Trajectory.failure(
                self.n,
                "failed",
                "exact",
                f"solver error: {err}",
                solve_time_s=time.perf_counter() - started,
            )
            return OCPSolution(failure)
        finally:
            if self._deadline is not None:
                self._deadline.deadline = None
        elapsed = time.perf_counter() - started
        stats = solver.stats()
        ret = stats.get("return_status", "unknown")
        t_f, x_nodes, u = self.unpack(sol["x"])
        if ret in IPOPT_OK:
            status, message = "ok", ret
        elif ret in IPOPT_INFEASIBLE:
            status = "infeasible"
            message = "believed: IPOPT converged to a point of local infeasibility"
        elif ret == IPOPT_STOPPED and deadline is not None:
            status = "failed"
            message = f"stopped at the deadline after {stats.get('iter_count', 0)} iterations"
        else:
            status, message = "failed", f"IPOPT: {ret}"
        knots = x_nodes[:: self.M]
        traj = Trajectory(
            t=np.linspace(0.0, t_f, self.N + 1),
            q=knots[:, : self.n],
            qd=knots[:, self.n :],
            tau=u * np.asarray(problem.arm.torque_limit),
            status=status,
            method="exact",
            solve_time_s=elapsed,
            iterations=int(stats.get("iter_count", 0)),
            message=message,
        )
        return OCPSolution(
            traj,
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            nodes=x_nodes,
            timed_out=ret == IPOPT_STOPPED and deadline is not None,
        )


#: Slack (m) under the body clearance that still counts as keeping it: far above IPOPT's
#: constraint tolerance, far below anything the verifier or a user could tell apart.
BODY_SLACK = 1e-6


def keeps_body_clearance(problem: Problem, solution: OCPSolution) -> bool:
    """Whether a solution keeps the body's clearance at every collocation node, exactly along
    each link (at least what the OCP's body rows ask, at their sample points)."""
    if problem.body is None or solution.nodes is None:
        return problem.body is None
    q = solution.nodes[:, : problem.arm.n]
    return keeps_clearance(
        problem.arm, q, np.zeros((0, 3)), problem.body, problem.clearance - BODY_SLACK
    )


def solve_body_lazily(
    ocp_of: Callable[[Structure], MinTimeOCP],
    problem: Problem,
    guess: Guess,
    *,
    lazy: bool = True,
    resolve: bool = True,
    **solve: Any,
) -> tuple[MinTimeOCP, OCPSolution]:
    """`MinTimeOCP.solve` for a task with a body, its rows added only where they are needed.

    The body's rows are half the NLP's constraints and seldom active at an optimum, yet they
    cost IPOPT most of its iterations (IPOPT alone took 3.6x the time with them over 30 cold
    starts of hera-reach tasks, the same t_f on every one; `bench/bench_exact.py` times the
    whole `solve`). So the task is solved without them first;
    an answer that keeps the body's clearance at every node is a KKT point of the whole NLP
    too (the left-out rows hold, with zero multipliers). Otherwise it is solved again with
    them, warm from that answer. Returns the OCP that gave the answer (its repairs must use
    the same rows) and the answer, whose iterations and time count both solves. ``ocp_of``
    gives the built OCP of a structure; ``lazy=False`` solves with every row at once
    (`OCPConfig.lazy_body`); ``resolve=False`` returns the first answer even where it cuts
    the body's clearance (`sank_into_body`; `resolve_with_body` goes on from it);
    ``solve`` goes to `MinTimeOCP.solve`."""
    structure = Structure.of(problem)
    if problem.body is None or not lazy:
        ocp = ocp_of(structure)
        return ocp, ocp.solve(problem, guess, **solve)
    relaxed = ocp_of(replace(structure, body=None))
    first = relaxed.solve(problem, guess, **solve)
    if not resolve or not sank_into_body(problem, relaxed, first):
        return relaxed, first
    return resolve_with_body(ocp_of, problem, first, **solve)


def sank_into_body(problem: Problem, ocp: MinTimeOCP, solution: OCPSolution) -> bool:
    """Whether ``solution``, solved by ``ocp`` without the body's rows, is an answer that
    cuts the body's clearance at a collocation node (the task has a body)."""
    return (
        problem.body is not None
        and ocp.structure.body is None
        and solution.trajectory.status == "ok"
        and not keeps_body_clearance(problem, solution)
    )


def resolve_with_body(
    ocp_of: Callable[[Structure], MinTimeOCP],
    problem: Problem,
    first: OCPSolution,
    start: Guess | None = None,
    **solve: Any,
) -> tuple[MinTimeOCP, OCPSolution]:
    """`solve_body_lazily`'s second solve: the task with its body's rows, warm from the
    answer ``first`` without them, which sank into the body, or from ``start`` where given
    (a guess out of the body); its iterations and time count both solves."""
    ocp = ocp_of(Structure.of(problem))
    if start is None:
        start = replace(first.warm_guess(), nodes=first.nodes)
    again = ocp.solve(problem, start, **solve)
    spent = first.trajectory.solve_time_s + again.trajectory.solve_time_s
    both = first.trajectory.iterations + again.trajectory.iterations
    traj = replace(again.trajectory, solve_time_s=spent, iterations=both)
    return ocp, replace(again, trajectory=traj)


def ocp_for(structure: Structure, config: OCPConfig | None = None) -> MinTimeOCP:
    """The built OCP for a structure, cached per process so every solve reuses it."""
    return _built_ocp(structure, config or OCPConfig())


@lru_cache(maxsize=32)
def _built_ocp(structure: Structure, config: OCPConfig) -> MinTimeOCP:
    return MinTimeOCP(structure, config)


def is_finite_traj(traj: Trajectory) -> bool:
    """Whether the trajectory has samples and every number in it is finite."""
    return (
        bool(len(traj.t))
        and all(np.all(np.isfinite(a)) for a in (traj.t, traj.q, traj.qd, traj.tau))
        and math.isfinite(traj.t_f)
    )
