# The learner of configs/default.yaml on the scenario hard-3uav-v1 (uavdef_jax/scenarios.py):
# 3 UAVs (not 5), an attack radius of 2 (not 3) and shots that kill with probability at
# most 0.6 (not 0.85). docs/scenarios.md gives the baselines' success there (intercept
# about 74%, pure pursuit about 29% of 10,000 episodes). It is the leaderboard's learner
# on that scenario (docs/leaderboard.md): 87.5% over 3 seeds.
env:
  scenario: hard-3uav-v1
  params:  # the training reward's shaping (configs/default.yaml), on top of the scenario
    approach_coef: 0.0
    threat_coef: 2.0
    crash_reward: -100.0
agent:
  actor_hidden: [100, 100, 300, 100, 10]
  critic_hidden: [100, 300, 100, 10]
  critic_output: linear
  observation_features: body_frame
  optimizer: adam
  actor_lr: 1.0e-4
  critic_lr: 1.0e-3
  gamma: 0.99
  target_sliding_factor: 0.2
  target_update_period: 10
  noise_sigma_min: 0.05
  noise_sigma_max: 0.8
  noise_final_fraction: 1.0
  noise_correlation: 0.9
  n_step: 3
  critic_layer_norm: true
  critic_bins: 0
  critic_v_min: -2.0
  critic_v_max: 2.0
  reward_scale: 0.01
  max_grad_norm: 1.0
  lr_final_fraction: 0.1
  twin_critics: true
  policy_delay: 2
  target_noise_sigma: 0.2
  target_noise_clip: 0.5
  actor_preactivation_penalty: 0.001
  policy_average: 0.999
replay:
  kind: uniform
  capacity: 1048576
  batch_size: 256
  alpha: 0.6
  mu: 1.0
  b: 0.0
  beta_start: 0.4
  beta_end: 1.0
  priority_eps: 1.0e-3
  staging: false
  staging_keep_fraction: 0.5
train:
  num_envs: 4096
  total_env_steps: 4480000
  steps_per_iteration: 1
  replay_ratio: 0.8
  warmup_env_steps: 245760
  num_chunks: 20
  checkpoint_every_chunks: 10
  keep_checkpoints: 2  # each holds the replay buffer: 91.5 MB on disk (docs/reliability.md)
  seed: 0
  eval_episodes: 2048
  greedy_eval_episodes: 4096
  greedy_eval_every_chunks: 1
