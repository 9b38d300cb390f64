# Residual RL on the PD law (merged over rl.yaml: `armtraj rl train --config` this file).
# The policy's action is a correction to `PDLaw`, gated off near the goal and held inside a
# speed governor (armtraj.envs.baselines.ResidualOnPD); training starts at the PD law itself.
env:
  base: pd
  # The correction's range, in acceleration-action units. A residual r held over a cruise
  # sets the speed to the law's plus r (of the limit): 0.5 let SAC learn a policy 1.6x slower
  # than the law within 150k steps (docs/rl.md); 0.2 keeps it within 20% of the law's speed.
  residual_scale: 0.2
  reward:
    time_penalty: 0.3  # the minimum-time term weighs 3x rl.yaml's: speed is what is learned
