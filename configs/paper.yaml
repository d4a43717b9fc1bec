# The paper's DDPG (MODEL.md, "DDPG as the paper describes it"): everything the
# paper specifies, MODEL.md's defaults for the rest. Its tanh critic cannot
# represent returns of +-100; configs/default.yaml is the tuned alternative.
env:
  num_uavs: 5
  params: {}            # MODEL.md's model unchanged (paper observation, team reward)
agent:
  actor_hidden: [100, 100, 300, 100, 10]
  critic_hidden: [100, 300, 100, 10]
  critic_output: tanh
  optimizer: rmsprop
  actor_lr: 1.0e-4      # not given by the paper
  critic_lr: 1.0e-3     # not given by the paper
  gamma: 0.99           # not given by the paper
  target_sliding_factor: 0.2
  target_update_period: 10
  # The paper's N(0, 1.5^2) in units of the bounds: 1.5 / 2 on a_par (on a_perp, bound 1,
  # it is 0.75 here where the paper's 1.5 saturates it). The paper's 0.9995^episode per
  # env slot ends at 0.78 after the ~500 episodes a slot sees in 2M env steps; here that
  # decay runs on global progress, so it is the same at any num_envs.
  noise_sigma_min: 0.75
  noise_sigma_max: 0.75
  noise_final_fraction: 0.78
  reward_scale: 1.0
  max_grad_norm: 0.0
replay:
  kind: prioritised
  capacity: 262144      # not given by the paper
  batch_size: 256       # not given by the paper
  alpha: 0.6
  mu: 1.0
  b: 0.0
  beta_start: 0.4
  beta_end: 1.0
  priority_eps: 1.0e-3
  staging: true
  staging_keep_fraction: 0.5   # not given by the paper
train:
  num_envs: 64
  total_env_steps: 2000000
  steps_per_iteration: 1
  replay_ratio: 0.8      # one update of 256 per iteration of 64 envs x 5 UAVs
  warmup_env_steps: 10000
  num_chunks: 40
  checkpoint_every_chunks: 10
  seed: 0
  eval_episodes: 2048
  greedy_eval_episodes: 256
  greedy_eval_every_chunks: 1
