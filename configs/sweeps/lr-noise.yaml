# Two actor learning rates x two widest exploration scales, 2 seeds each: 8 members that
# differ only in traced values, so one compiled program (about 7 GB of replay buffers).
#   python train.py --sweep configs/sweeps/lr-noise.yaml
base: ../default.yaml
seeds: [0, 1]
set: [train.total_env_steps=2240000]
grid:
  agent.actor_lr: [1.0e-4, 3.0e-4]
  agent.noise_sigma_max: [0.5, 0.8]
