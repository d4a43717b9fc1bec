# Population-based training of the default learner on hard-3uav-v1 (configs/hard.yaml):
# 8 members that start from a random sweep's draws of three traced fields; every 2 chunks
# (of 20) the worst 2 copy one of the best 2 (networks, optimiser states and replay
# buffer) and perturb its values. A member's train state is 319 MB (its 1M-transition
# replay buffer is most of it); the memory check counts each twice, 5.1 GB for the
# population. `--seeds 0 1 2` trains three independent populations in one program.
#   python train.py --pbt configs/pbt/hard.yaml
base: ../hard.yaml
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
