algo: ppo
steps: 3000000
distribution: /work/main/envs/hera-free.yaml
distribution_spec:
  name: hera-free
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
  - 0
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
command: armtraj rl train --algo ppo --steps 3000000 --out /tmp/rl/run-ppoFree --distribution
  /work/main/envs/hera-free.yaml --seed 1 --config /work/main/envs/rl-residual-pd.yaml
  --set train.max_minutes=30
env:
  dt: 0.01
  substeps: 20
  max_circles: 3
  max_episode_steps: 200
  reward:
    time_penalty: 3.0
    distance_weight: 0.5
    shaping_weight: 1.0
    success_bonus: 10.0
    failure_penalty: 10.0
  action_mode: acceleration
  base: pd
  residual_scale: 0.1
train:
  n_envs: 8
  eval_freq: 50000
  eval_episodes: 50
  eval_seed: 1000003
  checkpoint_freq: 200000
  max_minutes: 30
  torch_threads: 1
ppo:
  policy: MlpPolicy
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 512
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -1.0
