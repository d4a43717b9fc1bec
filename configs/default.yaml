# Tuned to learn well and fast on a 2-core CPU (`make train`, about 10 minutes).
# Departures from configs/paper.yaml, each for a measured reason (see README):
# - shaping: approach_coef 0 and threat_coef 2 drop the pull to fly straight at
#   the enemy (it teaches pure pursuit, ~70% success); crash_reward -100 so that
#   leaving the field is never cheaper than losing the target.
# - a linear critic with rewards scaled by 0.01 (a tanh critic cannot hold +-100).
# - Adam, a faster noise decay and a noise floor (each env slot sees few episodes).
# - TD3's stabilisers (twin critics, actor updated every 2nd step, target policy
#   smoothing), a 2^20 uniform buffer, learning rates decaying to 10%, and the
#   moving average of the actor (decay 0.999) as the evaluated policy: plain DDPG's
#   greedy success swung between 42% and 97% from one chunk to the next.
env:
  num_uavs: 5
  params:
    approach_coef: 0.0
    threat_coef: 2.0
    crash_reward: -100.0
agent:
  actor_hidden: [100, 100, 300, 100, 10]
  critic_hidden: [100, 300, 100, 10]
  critic_output: linear
  optimizer: adam
  actor_lr: 1.0e-4
  critic_lr: 1.0e-3
  gamma: 0.99
  target_sliding_factor: 0.2
  target_update_period: 10
  noise_sigma_init: 1.5
  noise_decay: 0.99
  noise_sigma_min: 0.1
  reward_scale: 0.01
  max_grad_norm: 1.0
  lr_final_fraction: 0.1
  twin_critics: true
  policy_delay: 2
  target_noise_sigma: 0.2
  target_noise_clip: 0.5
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
  num_envs: 64
  total_env_steps: 4480000
  steps_per_iteration: 1
  updates_per_iteration: 1
  warmup_env_steps: 6400
  iterations_per_chunk: 1000
  checkpoint_every_chunks: 10
  seed: 0
  eval_episodes: 2048
  greedy_eval_episodes: 1024
  greedy_eval_every_chunks: 1
