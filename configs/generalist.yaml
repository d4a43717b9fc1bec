# One generalist policy for the scenario ladder (docs/scenarios.md): the default learner
# (configs/default.yaml) trained with 3 UAVs on episodes that each draw one of the ladder's
# scenarios whole (env.randomize, uavdef_jax/env/randomize.py). sparse-kill-30uav-v1 is
# left out: its UAVs hear 1 neighbour, not 3, a different observation. The policy is
# shared by every UAV, so it plays each scenario at that scenario's own swarm size.
# On the leaderboard (docs/tuning.md, "Issue 24: the generalist on the ladder"): within 0.7
# points of the specialist on 3 of the 8 scenarios, 6.4-19.9 points behind on the others.
#   python train.py --config configs/generalist.yaml
env:
  num_uavs: 3
  params:  # the training reward's shaping (configs/default.yaml)
    approach_coef: 0.0
    threat_coef: 2.0
    crash_reward: -100.0
  randomize:
    scenario:
      choice: [paper-5uav-v1, fast-enemy-5uav-v1, noisy-3uav-v1, close-spawn-3uav-v1,
               hard-3uav-v1, hard-2uav-v1, low-kill-3uav-v1, lone-1uav-v1]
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
  total_env_steps: 8960000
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
