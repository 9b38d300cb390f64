algo: sac
steps: 1000000
distribution: hera-reach
distribution_spec:
  name: hera-reach
  arm: hera
  start:
  - 2.356
  - 0.0
  goal_ranges:
  - - 0.3
    - 2.8
  - - -1.5
    - 1.5
  circle_count:
  - 0
  - 3
  circle_rho:
  - 0.08
  - 0.3
  circle_angle:
  - 0.0
  - 3.141592653589793
  circle_radius:
  - 0.015
  - 0.04
  body: hera
  clearance: 0.005
  min_move: 0.2
  circle_margin: 0.005
  tool_speed_limit: null
seed: 1
command: armtraj rl train --algo sac --steps 1000000 --out runs/residual-pd --seed
  1 --config envs/rl-residual-pd.yaml --set train.max_minutes=70
env:
  dt: 0.01
  substeps: 20
  max_circles: 3
  max_episode_steps: 200
  reward:
    time_penalty: 0.3
    distance_weight: 0.5
    shaping_weight: 1.0
    success_bonus: 10.0
    failure_penalty: 10.0
  action_mode: acceleration
  base: pd
  residual_scale: 0.2
train:
  n_envs: 1
  eval_freq: 10000
  eval_episodes: 50
  eval_seed: 1000003
  checkpoint_freq: 25000
  max_minutes: 70
  torch_threads: 1
sac:
  policy: MlpPolicy
  learning_rate: 0.0003
  buffer_size: 300000
  learning_starts: 1000
  batch_size: 128
  gamma: 0.98
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs:
    net_arch:
    - 64
    - 64
