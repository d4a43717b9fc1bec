# Population-based training of the default learner on lone-1uav-v1, the ladder's weakest
# rung for the learner (36.1% over 3 seeds on the leaderboard): configs/hard.yaml's learner
# on that scenario with the leaderboard's budget for it (17.92M env steps, 4x the 3-UAV
# budget, so that its agent steps match). 8 members start from a random sweep's draws of
# three traced fields; every 2 chunks (of 20) the worst 2 copy one of the best 2 (networks,
# optimiser states and replay buffer) and perturb its values. configs/pbt/lone-random.yaml
# is the random search that starts from the same draws.
#   python train.py --pbt configs/pbt/lone.yaml
base: ../hard.yaml
set: [env.scenario=lone-1uav-v1, train.total_env_steps=17920000]
population: 8
seeds: [0]
exploit_every_chunks: 2
truncation: 0.25
resample_probability: 0.25
perturb_factors: [0.8, 1.25]
copy_replay: true
eval_episodes: 10000
space:
  agent.actor_lr: {log_uniform: [3.0e-5, 3.0e-4]}
  agent.critic_lr: {log_uniform: [3.0e-4, 3.0e-3]}
  agent.noise_sigma_max: {uniform: [0.4, 1.0]}
