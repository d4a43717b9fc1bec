# The random search that configs/pbt/lone.yaml is measured against, at the same compute:
# the same 8 starting draws per seed, the same member seeds and selection episodes, and
# no exploit step, so each member trains its first values to the end.
#   python train.py --pbt configs/pbt/lone-random.yaml --seeds 0 1 2
base: ../hard.yaml
set: [env.scenario=lone-1uav-v1, train.total_env_steps=17920000]
population: 8
seeds: [0]
exploit_every_chunks: 0
copy_replay: false
eval_episodes: 10000
space:
  agent.actor_lr: {log_uniform: [3.0e-5, 3.0e-4]}
  agent.critic_lr: {log_uniform: [3.0e-4, 3.0e-3]}
  agent.noise_sigma_max: {uniform: [0.4, 1.0]}
