# hera-reach without circles: the robot's body is the only obstacle (RL's best case).
name: hera-free
arm: hera
start: [2.356, 0.0]
circle_count: [0, 0]
