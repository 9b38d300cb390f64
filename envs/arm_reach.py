"""`ArmReach-v0`: reach a goal pose at rest in minimum time, on the OCP's own dynamics.

The step holds the torque constant and integrates ``arm.model.ode`` (the function the OCP and
the verifier use) with fixed-step RK4, compiled once per arm into one CasADi function that
returns the state at every substep. Limits and obstacles are checked at those substeps, on the
same grid density as the verifier (``substeps + 1`` points per step, ends included), so an
episode the env calls a success also passes :func:`armtraj.verify.verify`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from armtraj.arm import Arm, joint_positions_np, tool_velocity_np
from armtraj.check.tolerances import GOAL_Q_TOL, GOAL_QD_TOL, SPEED_RTOL
from armtraj.datagen.distributions import get_distribution
from armtraj.errors import InputError
from armtraj.geometry import body_gaps, circle_gaps
from armtraj.plotting import draw_scene
from armtraj.problem import Problem

#: ``torque``: a * torque_limit; ``acceleration``: computed torque for qdd = a * v_limit / dt.
ACTION_MODES = ("torque", "acceleration")
#: Gap features are clipped to this distance (m): farther obstacles read as "far".
_GAP_CLIP = 0.3
#: Angle features are clipped to this magnitude (rad); a valid pose never comes close.
_ANGLE_CLIP = 4 * math.pi


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms of `ArmReach-v0` (see the env docstring for the formula)."""

    time_penalty: float = 0.1  #: cost per step: the minimum-time objective
    distance_weight: float = 0.5  #: cost per step per rad of max|q - goal|: a dense pull
    shaping_weight: float = 1.0  #: weight of the potential-based shaping term
    success_bonus: float = 10.0  #: paid once when the terminal tolerances are met
    failure_penalty: float = 10.0  #: paid on collision or speed violation, beyond the
    #: time and distance costs of the rest of the horizon

    def __post_init__(self) -> None:
        for name in (
            "time_penalty",
            "distance_weight",
            "shaping_weight",
            "success_bonus",
            "failure_penalty",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"RewardConfig.{name}: must be finite and >= 0, got {value}")


#: Goal distance (rad) below which the speed enters the potential: stop near the goal only.
_SPEED_GATE = 0.05


def potential(q: np.ndarray, qd: np.ndarray, goal: np.ndarray) -> float:
    """Shaping potential: minus the log-distance to the success box, in tolerance units.

    Logarithms keep a gradient at every scale, from a radian away down to the 1e-3 rad and
    1e-2 rad/s tolerances, where a linear distance would be flat. The speed term is gated by
    ``exp(-max|q - goal| / 0.05)``, so cruising far from the goal is not penalised.
    """
    e = float(np.max(np.abs(q - goal)))
    e_qd = float(np.max(np.abs(qd))) / GOAL_QD_TOL
    return -(math.log1p(e / GOAL_Q_TOL) + math.exp(-e / _SPEED_GATE) * math.log1p(e_qd))


class ArmReachEnv(gym.Env):
    """Move a planar arm from rest to a goal pose at rest, as fast as possible, around obstacles.

    ## Description

    One episode is one armtraj planning task (`armtraj.problem/1`): an n-link planar arm starts
    at rest at ``start`` and must come to rest at ``goal`` without touching the circles or the
    robot's body profile and within its torque and speed limits. Tasks are drawn from a task
    distribution (``hera-reach`` by default) with the env's seeded generator, or given with
    ``reset(options={"problem": problem})`` (a :class:`~armtraj.problem.Problem` or its dict).
    The dynamics are the OCP's (``arm.model.ode``); torque is held over each control period
    ``dt`` and integrated with ``substeps`` RK4 steps.

    ## Action Space

    ``Box(-1, 1, (n,), float32)``. With ``action_mode="torque"`` (the default) the joint
    torques as fractions of the arm's torque limits. With ``action_mode="acceleration"`` the
    desired joint accelerations as fractions of ``velocity_limit / dt`` (|a| = 1 changes a
    joint's speed by its limit in one step), turned into the torque held over the step by the
    model's inverse dynamics at the step's start and clipped to the torque limits. HERA's
    joints are so light for their 9.9 N m that, at the default ``dt``, torque actions above
    about 2% of the limit on joint 2 pass its speed limit within one step, and joint 1's torque
    must be matched on joint 2 to within that; the acceleration mode decouples the joints and
    spreads the useful range over the whole Box. The torque actually applied is ``info["tau"]``
    and is what rollouts record, so the verifier judges it like any other trajectory.

    ## Observation Space

    ``Box(float32)`` of size ``8 n + 5 m + 1`` for ``m = max_circles`` slots (n = 2, m = 3: 32):

    | part                      | size | meaning                                         |
    |---------------------------|------|-------------------------------------------------|
    | ``q``                     | n    | joint angles (rad)                              |
    | ``qd / velocity_limit``   | n    | joint speeds as fractions of their limits       |
    | ``goal``                  | n    | goal angles (rad)                               |
    | ``goal - q``              | n    | error (rad)                                     |
    | ``tanh((goal - q) / 0.01)``| n   | the error at fine scale, for the final approach |
    | ``tanh(qd / 0.1)``        | n    | the speed at fine scale, for stopping           |
    | joint positions           | 2n   | x, y of joints 1..n (m, tool last)              |
    | ``(x, y, r, mask, gap)``  | 5m   | circle slots, zero-padded, mask 1 if present,   |
    |                           |      | gap = arm-to-circle distance clipped to 0.3 m   |
    | body gap                  | 1    | arm height over the body, clipped to 0.3 m      |

    ## Rewards

    ``r = -time_penalty - distance_weight * max|q' - goal| + shaping_weight * (phi(s') - phi(s))
    + success_bonus * success - failure_penalty * failure`` with ``phi = -(log1p(e / 1e-3) +
    exp(-e / 0.05) log1p(max|qd| / 1e-2))``, ``e = max|q - goal|``. The time penalty is the
    minimum-time objective; the distance cost (the integral of the error, which also falls
    fastest on the fastest motion) gives a dense pull from afar. The shaping is potential-based,
    so it telescopes to ``phi(s_T) - phi(s_0)``: it rewards ending near the goal at rest, with
    a gradient down to the tolerances, and leaves the objective intact (``phi(s_T)`` is not
    zeroed at failures, so a crash does not collect the potential of the goal). A failure costs
    ``failure_penalty`` plus the time and distance costs of staying at the crash state until
    the time limit, so crashing never beats waiting out the episode.

    ## Starting State

    The task's ``start`` pose at zero speed.

    ## Episode End

    Terminated with success when ``max|q - goal| <= 1e-3`` rad and ``max|qd| <= 1e-2`` rad/s at
    the end of a step (DESIGN.md's terminal tolerances). Terminated with failure when, at any
    substep, a link penetrates a circle or the body profile, a joint leaves its limits, or a
    joint speed exceeds its limit by more than the verifier's relative 1e-3: speed limits are
    enforced by termination, exactly as the verifier judges them. ``info`` has ``outcome``
    (``running``, ``success``, ``collision``, ``speed``, ``joint_limit``), ``is_success``,
    ``q``, ``qd`` and the applied torque ``tau``.

    ## Episode Truncation

    By the ``TimeLimit`` of the registration: ``max_episode_steps=200`` (2 s at the default
    ``dt``; the exact optimum of ``hera-reach`` tasks is 0.1-0.6 s).

    ## Arguments

    ``gymnasium.make("armtraj/ArmReach-v0", distribution="hera-reach", dt=0.01, substeps=20,
    max_circles=3, reward=None, action_mode="torque", horizon_steps=200, render_mode=None)``.
    ``distribution`` is a built-in name or a distribution file (``get_distribution``);
    ``reward`` a :class:`RewardConfig` or its dict; ``horizon_steps`` the time limit that a
    failure is charged up to (pass the ``max_episode_steps`` you use). ``dt = 0.01`` s is
    about 1/30 of a typical optimal motion, fine enough to lose at most a few percent of t_f
    to the control grid, coarse enough that an episode is 20-60 decisions long.

    ## Version History

    * v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        distribution: str = "hera-reach",
        dt: float = 0.01,
        substeps: int = 20,
        max_circles: int = 3,
        reward: RewardConfig | dict | None = None,
        action_mode: str = "torque",
        horizon_steps: int = 200,
        render_mode: str | None = None,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive number of seconds, got {dt}")
        if substeps < 1:
            raise ValueError(f"substeps: must be at least 1, got {substeps}")
        if max_circles < 0:
            raise ValueError(f"max_circles: must not be negative, got {max_circles}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']}")
        self.distribution = get_distribution(distribution)
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.max_circles = int(max_circles)
        self.reward_config = (
            RewardConfig(**reward) if isinstance(reward, dict) else (reward or RewardConfig())
        )
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode: expected one of {ACTION_MODES}, got {action_mode!r}")
        self.action_mode = action_mode
        # The TimeLimit wrapper's horizon, which the unwrapped env cannot see: failures are
        # charged the costs of the steps left until it.
        self.horizon_steps = int(horizon_steps)
        self.render_mode = render_mode
        self.n = self.distribution.sample(seed=0, index=0).arm.n

        n, m = self.n, self.max_circles
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        size = 8 * n + 5 * m + 1
        high = np.full(size, _ANGLE_CLIP, np.float32)  # every feature is clipped to this box
        self.observation_space = spaces.Box(-high, high, (size,), np.float32)

        self._steppers: dict[Arm, ca.Function] = {}
        self.problem: Problem | None = None
        self._x = np.zeros(2 * n)
        self._steps = 0
        self._tau = np.zeros(n)
        self._simulated: tuple | None = None  # the last `_simulate`: its inputs and result

    # ----------------------------------------------------------------- dynamics

    def _stepper(self, arm: Arm) -> ca.Function:
        """RK4 over one control period as one CasADi function: states at every substep."""
        if arm not in self._steppers:
            n = arm.n
            x0 = ca.SX.sym("x", 2 * n)
            tau = ca.SX.sym("tau", n)
            h = ca.SX.sym("h")
            states = [x0]
            x = x0
            for _ in range(self.substeps):
                x = arm.model.rk4_step(x, tau, h)
                states.append(x)
            self._steppers[arm] = ca.Function("step", [x0, tau, h], [ca.horzcat(*states)])
        return self._steppers[arm]

    # ------------------------------------------------------------- observation

    def _obs(self, body_gap: float | None = None) -> np.ndarray:
        """Observation of the current state; ``body_gap`` if the caller already has it."""
        p = self.problem
        n = self.n
        q, qd = self._x[:n], self._x[n:]
        goal = np.asarray(p.goal)
        vlim = np.asarray(p.arm.velocity_limit)
        joints = joint_positions_np(p.arm, q)[1:].reshape(-1)
        slots = np.zeros((self.max_circles, 5))
        circles = p.circles_array
        if len(circles):
            gaps = circle_gaps(p.arm, q, circles).min(axis=0)
            slots[: len(circles), :3] = circles
            slots[: len(circles), 3] = 1.0
            slots[: len(circles), 4] = np.clip(gaps, -_GAP_CLIP, _GAP_CLIP)
        if body_gap is None:
            body_gap = _GAP_CLIP if p.body is None else float(np.min(body_gaps(p.arm, q, p.body)))
        body = float(np.clip(body_gap, -_GAP_CLIP, _GAP_CLIP))
        obs = np.concatenate(
            [
                q,
                qd / vlim,
                goal,
                goal - q,
                np.tanh((goal - q) / 0.01),
                np.tanh(qd / 0.1),
                joints,
                slots.reshape(-1),
                [body],
            ]
        )
        return np.clip(obs, -_ANGLE_CLIP, _ANGLE_CLIP).astype(np.float32)

    def _info(self, outcome: str) -> dict[str, Any]:
        n = self.n
        return {
            "outcome": outcome,
            "is_success": outcome == "success",
            "t": self._steps * self.dt,
            "q": self._x[:n].copy(),
            "qd": self._x[n:].copy(),
            "tau": self._tau.copy(),
        }

    # ---------------------------------------------------------------- gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: a task drawn from ``self.np_random``, or ``options["problem"]``."""
        super().reset(seed=seed)
        problem = (options or {}).get("problem")
        if problem is None:
            problem = self.distribution.sample(seed=int(self.np_random.integers(2**31)), index=0)
        elif isinstance(problem, dict):
            problem = Problem.from_dict(problem)
        elif not isinstance(problem, Problem):
            raise InputError(
                f"options['problem']: expected a Problem or its dict, got {type(problem).__name__}"
            )
        if problem.arm.n != self.n:
            raise InputError(f"problem.arm: this env has {self.n} joints, got {problem.arm.n}")
        if len(problem.circles) > self.max_circles:
            raise InputError(
                f"problem.circles: {len(problem.circles)} circles, this env has "
                f"max_circles={self.max_circles}"
            )
        self.problem = problem
        self._x = np.concatenate([np.asarray(problem.start, float), np.zeros(self.n)])
        self._steps = 0
        self._tau = np.zeros(self.n)
        return self._obs(), self._info("running")

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the action's torque over one control period: Gymnasium's 5-tuple."""
        if self.problem is None:
            raise RuntimeError("ArmReachEnv.step: call reset() first")
        p, n, cfg = self.problem, self.n, self.reward_config
        tau, states = self._simulate(action)
        self._tau = tau
        goal = np.asarray(p.goal)
        phi0 = potential(self._x[:n], self._x[n:], goal)
        self._x = states[-1].copy()
        self._steps += 1
        body = None if p.body is None else body_gaps(p.arm, states[:, :n], p.body).min(axis=-1)
        outcome = self._judge(states, body)
        q, qd = self._x[:n], self._x[n:]
        reward = (
            -cfg.time_penalty
            - cfg.distance_weight * float(np.max(np.abs(q - goal)))
            + cfg.shaping_weight * (potential(q, qd, goal) - phi0)
        )
        if outcome == "success":
            reward += cfg.success_bonus
        elif outcome != "running":
            # As if stuck at the crash for the rest of the horizon, plus the penalty: a crash
            # never beats waiting out the time limit.
            left = max(self.horizon_steps - self._steps, 0)
            stuck = cfg.time_penalty + cfg.distance_weight * float(np.max(np.abs(q - goal)))
            reward -= cfg.failure_penalty + left * stuck
        obs = self._obs(None if body is None else float(body[-1]))
        return obs, float(reward), outcome != "running", False, self._info(outcome)

    def preview(self, action: np.ndarray) -> np.ndarray:
        """The states ``(substeps + 1, 2n)`` that `step` with ``action`` would pass through
        from the current state, without taking the step (the same computation, so the same
        numbers)."""
        if self.problem is None:
            raise RuntimeError("ArmReachEnv.preview: call reset() first")
        return self._simulate(action)[1]

    def exceeds_speed_limits(self, states: np.ndarray) -> bool:
        """Whether any of ``states`` passes a joint's speed limit, or the tool's, by more
        than the verifier's relative tolerance: the env's (and the verifier's) speed rule."""
        p, n = self.problem, self.n
        q, qd = states[:, :n], states[:, n:]
        if np.any(np.abs(qd) > np.asarray(p.arm.velocity_limit) * (1 + SPEED_RTOL)):
            return True
        if p.tool_speed_limit is not None:
            v = np.linalg.norm(tool_velocity_np(p.arm, q, qd), axis=-1)
            return bool(np.max(v) > p.tool_speed_limit * (1 + SPEED_RTOL))
        return False

    def _simulate(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The torque ``action`` holds and the states at every substep of the step. The last
        result is kept, so a `step` after a `preview` of its action simulates nothing again."""
        a = np.clip(np.asarray(action, float).reshape(self.n), -1.0, 1.0)
        key = (self.problem.arm, self._x.tobytes(), a.tobytes())
        if self._simulated is not None and self._simulated[0] == key:
            return self._simulated[1]
        tau = self._torque(a)
        states = np.asarray(
            self._stepper(self.problem.arm)(self._x, tau, self.dt / self.substeps)
        ).T
        self._simulated = (key, (tau, states))
        return tau, states

    def _torque(self, a: np.ndarray) -> np.ndarray:
        """The torque held over the step: scaled action, or computed torque for an acceleration."""
        limit = np.asarray(self.problem.arm.torque_limit)
        if self.action_mode == "torque":
            return a * limit
        n = self.n
        qdd = a * np.asarray(self.problem.arm.velocity_limit) / self.dt
        tau = np.asarray(
            self.problem.arm.model.inverse_dynamics(self._x[:n], self._x[n:], qdd)
        ).ravel()
        return np.clip(tau, -limit, limit)

    def _judge(self, states: np.ndarray, body: np.ndarray | None) -> str:
        """Outcome of the step from the states at its substeps and their body gaps."""
        p, n = self.problem, self.n
        q = states[:, :n]
        if not np.all(np.isfinite(states)) or self.exceeds_speed_limits(states):
            return "speed"
        if p.circles and circle_gaps(p.arm, q, p.circles_array).min() < 0:
            return "collision"
        if body is not None and np.min(body) < 0:
            return "collision"
        if p.arm.joint_limits is not None:
            lo, hi = np.asarray(p.arm.joint_limits).T
            if np.any(q < lo) or np.any(q > hi):
                return "joint_limit"
        x = states[-1]
        if (
            np.max(np.abs(x[:n] - np.asarray(p.goal))) <= GOAL_Q_TOL
            and np.max(np.abs(x[n:])) <= GOAL_QD_TOL
        ):
            return "success"
        return "running"

    # --------------------------------------------------------------- rendering

    def render(self) -> np.ndarray | None:
        """An RGB frame of the scene and the arm (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array" or self.problem is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # heavy: matplotlib
        from matplotlib.figure import Figure  # heavy: matplotlib

        fig = Figure(figsize=(4, 3), dpi=80)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        draw_scene(ax, self.problem)
        pts = joint_positions_np(self.problem.arm, self._x[: self.n])
        ax.plot(pts[:, 0], pts[:, 1], "-o", color="#2f80ed", lw=3, ms=4)
        ax.set_title(f"t = {self._steps * self.dt:.3f} s", fontsize=8)
        fig.tight_layout()
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Drop the built CasADi steppers."""
        self._steppers.clear()
