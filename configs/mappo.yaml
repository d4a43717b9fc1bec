# MAPPO: configs/ppo.yaml with a centralised critic (agent.critic_input: team): UAV i's
# value reads its own observation and the mean of an embedding of each team-mate's
# (`uavdef_jax.agents.ppo.TeamCritic`, the same parameters for any swarm size); the actor
# still reads only its own observation. docs/tuning.md has the runs behind these values.
env:
  num_uavs: 5
  params:
    approach_coef: 0.0
    threat_coef: 2.0
    crash_reward: -100.0
agent:
  kind: ppo
  critic_input: team
  team_embedding: 64
  actor_hidden: [128, 128]
  critic_hidden: [256, 256]
  actor_output: clip
  observation_features: body_frame
  optimizer: adam
  actor_lr: 3.0e-3
  critic_lr: 3.0e-3
  lr_final_fraction: 0.1
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  entropy_coef: 0.0
  value_coef: 0.5
  ppo_epochs: 2
  ppo_minibatches: 32
  log_std_init: -0.5
  reward_scale: 0.01
train:
  num_envs: 4096
  total_env_steps: 6291456
  steps_per_iteration: 16
  num_chunks: 24
  checkpoint_every_chunks: 10
  keep_checkpoints: 2
  seed: 0
  eval_episodes: 2048
  greedy_eval_episodes: 4096
  greedy_eval_every_chunks: 1
