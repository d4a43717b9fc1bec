# IPPO: PPO with one actor and one critic shared by every UAV, each reading its own
# observation (agent.kind: ppo, agent.critic_input: own), for `python train.py --config
# configs/ppo.yaml --num-envs 4096` on a 2-core CPU. The env's shaping is the default
# config's (configs/default.yaml says why). A rollout is 16 cycles of every env slot
# (train.steps_per_iteration); each is learned from in 2 epochs of 32 minibatches (2048
# team steps each), 96 rollouts (6.29M env steps) in 24 chunks. The replay section does
# not apply to PPO. docs/tuning.md ("Issue 23") has the runs behind these values:
# learning rates of 3e-3 (1e-3 and 3e-4 took too small steps: an approximate KL per
# update of 0.003 and 0.001), rollouts of 16 cycles (of 4: the policy narrowed early and
# stalled near 93%), a critic of [256, 256] (one of [128, 128] learned so much less per
# env step that it reached 95% later), and 2 epochs of 32 minibatches rather than 4 of
# 16: the same 64 updates a rollout at half the cost, as much learned per env step, so
# 99% greedy success after 366 s where 4 epochs had not reached it in 800-1100 s.
env:
  num_uavs: 5
  params:
    approach_coef: 0.0
    threat_coef: 2.0
    crash_reward: -100.0
agent:
  kind: ppo
  critic_input: own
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
