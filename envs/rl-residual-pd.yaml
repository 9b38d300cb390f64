# Residual RL on the PD law (merged over rl.yaml: `armtraj rl train --config` this file).
# The policy's action is a correction to `PDLaw`, gated off near the goal and held inside a
# speed governor (armtraj.envs.baselines.ResidualOnPD); training starts at the PD law itself.
env:
  base: pd
  residual_scale: 0.5  # the correction's range, in acceleration-action units
