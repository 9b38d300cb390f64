"""What fixes a built OCP: its discretisation settings and the shape of the task."""

from __future__ import annotations

from dataclasses import dataclass, replace

from armtraj.arm import Arm
from armtraj.geometry import Body
from armtraj.problem import Problem


@dataclass(frozen=True)
class OCPConfig:
    """Discretisation and solver settings of the exact OCP."""

    N: int = 50  #: number of intervals (piecewise-constant torque)
    substeps: int = 3  #: Radau collocation points per interval; speeds bounded at each
    body_points: int = 5  #: sample points per link for the body profile
    speed_backoff: float = 2e-4  #: relative margin on speed limits inside the OCP
    torque_weight: float = 1e-4  #: weight (s) of mean squared scaled torque: picks a smooth optimum
    max_iter: int = 1000  #: IPOPT iteration cap
    tol: float = 1e-8  #: IPOPT convergence tolerance
    max_cpu_time: float = 60.0  #: per-solve time limit (s); past it the solve is `failed`
    #: floor of the upper bound on t_f (s); a task whose own time scale is longer (slow
    #: speed or tool-speed limits, long detours) gets a bound from it (`time_bound`)
    t_max: float = 10.0
    #: margin (rad) kept from joint limits at every node: IPOPT's bound relaxation and the
    #: simulation's drift from the collocation states are far below it; ``solve`` widens it
    #: by what the verifier measures between nodes if that is ever more
    joint_backoff: float = 1e-5
    #: solve without the body's rows first and add them only where the answer cuts the
    #: body's clearance (`armtraj.ocp.transcription.solve_body_lazily`): the same optima,
    #: a third of the time
    lazy_body: bool = True

    def __post_init__(self) -> None:
        if self.N < 2 or self.substeps < 1 or self.body_points < 2:
            raise ValueError("OCPConfig: N >= 2, substeps >= 1 and body_points >= 2 required")
        if not 0 <= self.speed_backoff < 0.1:
            raise ValueError("OCPConfig.speed_backoff: must be in [0, 0.1)")
        if not 0 <= self.joint_backoff < 0.1:
            raise ValueError("OCPConfig.joint_backoff: must be in [0, 0.1) rad")
        if not self.t_max > 0 or not self.max_cpu_time > 0:
            raise ValueError("OCPConfig: t_max and max_cpu_time must be positive")


@dataclass(frozen=True)
class Structure:
    """What fixes the shape of the NLP; tasks that share it share one built solver."""

    arm: Arm
    n_circles: int
    body: Body | None
    tool_limit: bool

    @classmethod
    def of(cls, problem: Problem) -> Structure:
        """The structure of a task (joint limits are bounds, not structure)."""
        arm = replace(problem.arm, joint_limits=None)  # joint limits are bounds, not structure
        return cls(arm, len(problem.circles), problem.body, problem.tool_speed_limit is not None)
