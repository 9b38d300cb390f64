# Residual RL on the PD law (merged over rl.yaml: `armtraj rl train --algo ppo --config` this
# file). The policy's action is a correction to `PDLaw`, gated off near the goal, held inside
# a speed governor and a one-step speed shield (armtraj.envs.baselines.ResidualOnPD); training
# starts at the PD law itself. The shipped policy trained with it on obstacle-free tasks
# (`--distribution envs/hera-free.yaml`): on hera-reach the collisions drown the speed signal
# (armtraj/shipped/rl/RL_CARD.md, docs/rl.md).
env:
  base: pd
  # The correction's range, in acceleration-action units: +0.1 held over a cruise takes the
  # law's 90% of the speed limit to the governor's 99%, the one gain the shield leaves to
  # learn there (docs/rl.md); 0.2 and 0.5 let SAC and PPO drift to slower policies.
  residual_scale: 0.1
  reward:
    time_penalty: 3.0  # 30x rl.yaml's: a step saved is worth more than the value's noise
train:
  n_envs: 8
  eval_freq: 50000
  checkpoint_freq: 200000
ppo:
  learning_rate: 3.0e-4
  n_steps: 512
  batch_size: 512
  n_epochs: 5
  gamma: 0.99
  policy_kwargs:
    net_arch: [64, 64]
    log_std_init: -1.0  # exploration std 0.37 of the residual's range
