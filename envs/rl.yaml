# Defaults of `armtraj rl train`. A --config file is merged over this one, then --set KEY=VALUE.
# The resolved configuration is written to RUN/config.yaml.

env:
  dt: 0.01             # control period (s)
  substeps: 20         # RK4 steps per control period (= the verifier's 21 check points)
  max_circles: 3       # padded circle slots in the observation
  max_episode_steps: 200
  action_mode: acceleration  # decoupled joints; "torque" is the env's default (see docs/rl.md)
  reward:
    time_penalty: 0.1
    distance_weight: 0.5
    shaping_weight: 1.0
    success_bonus: 10.0
    failure_penalty: 10.0

train:
  n_envs: 1              # parallel environments (DummyVecEnv)
  eval_freq: 10000       # steps between evaluations on fixed held-out tasks
  eval_episodes: 50      # held-out tasks per evaluation
  eval_seed: 1000003     # distribution seed of the held-out evaluation tasks
  checkpoint_freq: 25000 # steps between SB3 checkpoints (with the replay buffer)
  max_minutes: null      # wall-clock budget; training stops cleanly when it is spent
  torch_threads: 1

sac:
  policy: MlpPolicy
  learning_rate: 3.0e-4
  buffer_size: 300000
  learning_starts: 1000
  batch_size: 128
  gamma: 0.98
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs:
    net_arch: [64, 64]   # 2 shared cores: small nets buy more updates per hour

td3:
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  action_noise_std: 0.1  # Gaussian exploration noise, fraction of the torque limit
  policy_kwargs:
    net_arch: [256, 256]

ppo:
  policy: MlpPolicy
  learning_rate: 3.0e-4
  n_steps: 2048
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch: [64, 64]
