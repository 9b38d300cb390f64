"""n-link planar arm: parameters, presets, kinematics and dynamics.

The dynamics are written once, symbolically in CasADi, from the Lagrangian: the mass matrix
from the link Jacobians, Coriolis terms from its derivatives and gravity from the potential.
The same symbolic expressions are wrapped as CasADi functions that evaluate numerically, so
the OCP, the verifier and the environment share one definition.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import casadi as ca
import numpy as np

#: Link 1 points within this distance of the shoulder (the mount) are exempt from the body check.
MOUNT_RADIUS = 0.02


@dataclass(frozen=True)
class Arm:
    """Parameters of an n-link planar arm (SI units; see DESIGN.md for the conventions)."""

    lengths: tuple[float, ...]  #: link lengths L (m)
    com: tuple[float, ...]  #: distance from each joint to its link's centre of mass c (m)
    inertia: tuple[float, ...]  #: moment of inertia about each centre of mass I (kg m^2)
    mass: tuple[float, ...]  #: link masses m (kg)
    torque_limit: tuple[float, ...]  #: symmetric joint torque bounds (N m)
    velocity_limit: tuple[float, ...]  #: symmetric joint speed bounds (rad/s)
    gravity: float = 0.0  #: gravitational acceleration along -y (m/s^2)
    joint_limits: tuple[tuple[float, float], ...] | None = None  #: [[lo, hi], ...] (rad)
    name: str | None = field(default=None, compare=False)  #: preset name, if any

    @property
    def n(self) -> int:
        """The number of links."""
        return len(self.lengths)

    @cached_property
    def model(self) -> ArmModel:
        """Symbolic and numeric dynamics, built on first use and shared by equal arms (every
        problem read from a file has its own Arm; building the model costs milliseconds)."""
        return _model_of(self)

    def __getstate__(self) -> dict:
        # The CasADi model is rebuilt on demand rather than pickled to worker processes.
        return {k: v for k, v in self.__dict__.items() if k != "model"}

    def to_dict(self) -> dict:
        """The arm as the problem file's arm object."""
        d = {
            "lengths": list(self.lengths),
            "com": list(self.com),
            "inertia": list(self.inertia),
            "mass": list(self.mass),
            "torque_limit": list(self.torque_limit),
            "velocity_limit": list(self.velocity_limit),
            "gravity": self.gravity,
        }
        if self.joint_limits is not None:
            d["joint_limits"] = [list(lim) for lim in self.joint_limits]
        return d


def hera_arm() -> Arm:
    """The HERA robot's 2-link arm: Table 1 of the paper, limits from its X540 servos."""
    return Arm(
        lengths=(0.130, 0.132),
        com=(239e-6, 64.192e-3),
        inertia=(1.325e-3, 1.325e-3),
        mass=(0.171, 0.292),
        torque_limit=(9.9, 9.9),
        velocity_limit=(4.16, 2.68),
        name="hera",
    )


def planar3_arm() -> Arm:
    """A 3-link example arm: HERA's two links with a light 0.09 m wrist link (uniform rods)."""
    return Arm(
        lengths=(0.130, 0.132, 0.090),
        com=(239e-6, 64.192e-3, 0.045),
        inertia=(1.325e-3, 1.325e-3, 0.12 * 0.09**2 / 12),
        mass=(0.171, 0.292, 0.12),
        torque_limit=(9.9, 9.9, 4.0),
        velocity_limit=(4.16, 2.68, 3.0),
        name="planar3",
    )


PRESETS = {"hera": hera_arm, "planar3": planar3_arm}

#: Rest pose of each preset: the start of the paper's cases and of `hera-reach`.
REST_POSES = {"hera": (2.356, 0.0), "planar3": (2.356, 0.0, 0.0)}


def preset(name: str) -> Arm:
    """The preset arm called name (KeyError names the presets)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise KeyError(f"unknown arm preset {name!r}; known: {sorted(PRESETS)}") from None


def _point_positions(arm: Arm, q, lib=ca):
    """Joint positions p_0 (shoulder) .. p_n (tool) as a list of (x, y) pairs."""
    phi = 0
    x, y = 0, 0
    points = [(x, y)]
    for i in range(arm.n):
        phi = phi + q[i]
        x = x + arm.lengths[i] * lib.cos(phi)
        y = y + arm.lengths[i] * lib.sin(phi)
        points.append((x, y))
    return points


class ArmModel:
    """Symbolic dynamics and kinematics of an arm, with numeric CasADi functions.

    Attributes are CasADi ``Function`` objects that accept numbers (returning ``DM``) or
    symbols; use them inside OCPs and call ``np.asarray`` on their numeric results.
    """

    def __init__(self, arm: Arm):
        n = arm.n
        q = ca.SX.sym("q", n)
        qd = ca.SX.sym("qd", n)
        tau = ca.SX.sym("tau", n)
        phi = ca.cumsum(q)
        # Centres of mass and their velocity Jacobians; link angular speed is cumsum(qd).
        H = ca.SX.zeros(n, n)
        potential = 0
        joint = ca.vertcat(0, 0)
        for i in range(n):
            direction = ca.vertcat(ca.cos(phi[i]), ca.sin(phi[i]))
            centre = joint + arm.com[i] * direction
            Jv = ca.jacobian(centre, q)
            Jw = ca.DM([[1.0] * (i + 1) + [0.0] * (n - i - 1)])
            H += arm.mass[i] * (Jv.T @ Jv) + arm.inertia[i] * (Jw.T @ Jw)
            potential += arm.mass[i] * arm.gravity * centre[1]
            joint = joint + arm.lengths[i] * direction
        H = ca.simplify(H)
        kinetic = 0.5 * qd.T @ H @ qd
        # Lagrange: d/dt(H qd) - dT/dq = H qdd + [dH/dt qd - dT/dq] = H qdd + C.
        C = ca.jacobian(H @ qd, q) @ qd - ca.gradient(kinetic, q)
        G = ca.gradient(potential, q)
        qdd = ca.solve(H, tau - C - G)
        tool = joint
        tool_velocity = ca.jacobian(tool, q) @ qd
        points = _point_positions(arm, q)
        joints_xy = ca.horzcat(*[ca.vertcat(px, py) for px, py in points])  # 2 x (n+1)

        self.n = n
        self.mass_matrix = ca.Function("H", [q], [H], ["q"], ["H"])
        self.coriolis = ca.Function("C", [q, qd], [C], ["q", "qd"], ["C"])
        self.gravity = ca.Function("G", [q], [G], ["q"], ["G"])
        self.forward_dynamics = ca.Function("qdd", [q, qd, tau], [qdd], ["q", "qd", "tau"], ["qdd"])
        qdd_sym = ca.SX.sym("qdd", n)
        self.inverse_dynamics = ca.Function(
            "tau", [q, qd, qdd_sym], [H @ qdd_sym + C + G], ["q", "qd", "qdd"], ["tau"]
        )
        self.energy = ca.Function("E", [q, qd], [kinetic + potential], ["q", "qd"], ["E"])
        self.joint_positions = ca.Function("joints", [q], [joints_xy], ["q"], ["xy"])
        self.tool_velocity = ca.Function("v_tool", [q, qd], [tool_velocity], ["q", "qd"], ["v"])
        x = ca.vertcat(q, qd)
        self.ode = ca.Function("ode", [x, tau], [ca.vertcat(qd, qdd)], ["x", "tau"], ["xdot"])

    def rk4_step(self, x, tau, h, k1=None):
        """One classical Runge-Kutta step of length ``h`` under constant ``tau`` (numbers or
        CasADi symbols), from ``k1 = ode(x, tau)`` where the caller has it already: the one
        RK4 of the project (environment, fast check)."""
        k1 = self.ode(x, tau) if k1 is None else k1
        k2 = self.ode(x + h / 2 * k1, tau)
        k3 = self.ode(x + h / 2 * k2, tau)
        k4 = self.ode(x + h * k3, tau)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def rhs(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Numeric state derivative [qd, qdd] for state x = [q, qd]."""
        return np.asarray(self.ode(x, tau)).ravel()


@lru_cache(maxsize=32)
def _model_of(arm: Arm) -> ArmModel:
    return ArmModel(arm)


def joint_positions_np(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Joint positions for a batch of configurations: q (..., n) -> (..., n+1, 2), vectorised."""
    q = np.asarray(q, dtype=float)
    phi = np.cumsum(q, axis=-1)
    steps = np.stack([np.cos(phi), np.sin(phi)], axis=-1) * np.asarray(arm.lengths)[:, None]
    zeros = np.zeros(q.shape[:-1] + (1, 2))
    return np.concatenate([zeros, np.cumsum(steps, axis=-2)], axis=-2)


def tool_velocity_np(arm: Arm, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Cartesian velocity of the tool point for a batch: (..., n) -> (..., 2), vectorised."""
    phi = np.cumsum(np.asarray(q, float), axis=-1)
    omega = np.cumsum(np.asarray(qd, float), axis=-1)
    L = np.asarray(arm.lengths)
    vx = -(L * np.sin(phi) * omega).sum(-1)
    vy = (L * np.cos(phi) * omega).sum(-1)
    return np.stack([vx, vy], axis=-1)
