"""DESIGN.md's tolerances: the verifier, the fast check and the environment all use these."""

#: Torque within limits, relative.
TORQUE_RTOL = 1e-6
#: Joint and tool speed within limits, relative (between knots too).
SPEED_RTOL = 1e-3
#: At t_f: max |q - goal| (rad).
GOAL_Q_TOL = 1e-3
#: At t_f: max |qd| (rad/s).
GOAL_QD_TOL = 1e-2
