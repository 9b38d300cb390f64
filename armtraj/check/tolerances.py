"""DESIGN.md's tolerances: the verifier, the fast check and the environment all use these."""

#: Torque within limits, relative.
TORQUE_RTOL = 1e-6
#: Joint and tool speed within limits, relative (between knots too).
SPEED_RTOL = 1e-3
#: At t_f: max |q - goal| (rad).
GOAL_Q_TOL = 1e-3
#: At t_f: max |qd| (rad/s).
GOAL_QD_TOL = 1e-2
#: Goal tolerances (rad) at which RL rollouts are also scored, loosest first. Each rung's speed
#: tolerance keeps DESIGN.md's ratio (``GOAL_QD_TOL / GOAL_Q_TOL`` = 10 rad/s per rad), so the
#: finest rung is DESIGN.md's own box, where the environment ends an episode as a success.
LADDER = (1e-1, 1e-2, 1e-3)
#: Speed tolerance (rad/s) per rad of a ladder rung's goal tolerance.
LADDER_QD_PER_Q = GOAL_QD_TOL / GOAL_Q_TOL
