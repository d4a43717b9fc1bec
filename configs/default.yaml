# Tuned for `python train.py --num-envs 4096` on a 2-core CPU (`make train`, about
# 10 minutes of training); every unit is independent of num_envs (README, "Training").
# Departures from configs/paper.yaml, each for a measured reason (docs/tuning.md):
# - shaping: approach_coef 0 and threat_coef 2 drop the pull to fly straight at
#   the enemy (it teaches pure pursuit, ~70% success); crash_reward -100 so that
#   leaving the field is never cheaper than losing the target.
# - both networks read the observation followed by its relative geometry in each
#   UAV's heading frame (agent.observation_features: body_frame): with the raw
#   world-frame observation alone, 3 seeds were at 0.81-0.83 greedy success where
#   they were at 0.98-0.99 with it, after the same 1.23M env steps.
# - a linear critic with rewards scaled by 0.01 (a tanh critic cannot hold +-100).
# - Adam; each env slot explores with its own fixed noise scale in [0.05, 0.8] (units
#   of the action bounds), the noise correlated over about a second (AR(1), 0.9);
#   3-step returns; LayerNorm in the critic.
# - a penalty of 0.001 mean(u^2) on the actor's pre-tanh output: without it the tanh
#   saturates and each seed's throttle locks at one bound for the whole run.
# - the budget as a replay ratio of 0.8: 64 updates of 256 per iteration of 4096 envs,
#   4.48M env steps (66,112 updates, the learning rates decaying over them).
# - a warm-up of one episode's length (60 iterations of 4096 envs): at 4096 envs no
#   episode has ended before then, and updates on such a buffer do not help (w3, w4).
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
