# The ablation study of RESULTS.md: each variant flips one design choice of
# configs/default.yaml. Variants that differ only in traced values (small_tau,
# one_noise_scale, white_noise, no_preactivation_penalty and base) train in one
# program; each other variant is a group of its own.
#   python train.py --sweep configs/sweeps/ablations.yaml --seeds 0 1 2
base: ../default.yaml
seeds: [0, 1]
eval_episodes: 2000
variants:
  base:
    about: "configs/default.yaml as it is"
    set: []
  prioritised_replay:
    about: "prioritised replay (alpha 0.6, beta 0.4->1) instead of uniform"
    set: [replay.kind=prioritised]
  staging_filter:
    about: "prioritised replay and the paper's staging filter (keep 50% by absolute TD error)"
    set: [replay.kind=prioritised, replay.staging=true]
  tanh_critic:
    about: "the paper's tanh critic output instead of linear"
    set: [agent.critic_output=tanh]
  small_tau:
    about: "targets tracked every update with tau 0.005 instead of k 0.2 every 10"
    set: [agent.target_sliding_factor=0.995, agent.target_update_period=1]
  raw_observation:
    about: "the networks read the observation alone, without its body-frame geometry"
    set: [agent.observation_features=raw]
  egocentric_obs:
    about: "the env's egocentric observation, read as it is, instead of the paper's with its body-frame geometry"
    set: [env.params.observation_mode=egocentric, agent.observation_features=raw]
  rmsprop:
    about: "the paper's RMSProp instead of Adam"
    set: [agent.optimizer=rmsprop]
  one_step_returns:
    about: "1-step TD targets instead of 3-step"
    set: [agent.n_step=1]
  no_layer_norm:
    about: "no LayerNorm in the critic"
    set: [agent.critic_layer_norm=false]
  one_noise_scale:
    about: "every env slot explores with the mean scale 0.425 instead of its own in [0.05, 0.8]"
    set: [agent.noise_sigma_min=0.425, agent.noise_sigma_max=0.425]
  white_noise:
    about: "uncorrelated exploration noise instead of AR(1) with rho 0.9"
    set: [agent.noise_correlation=0.0]
  no_preactivation_penalty:
    about: "no penalty on the actor's pre-tanh output (it saturates)"
    set: [agent.actor_preactivation_penalty=0.0]
  neighbour_critic:
    about: "the critic also reads the actions its neighbours took (a centralised critic of the UAV and its 3 nearest)"
    set: [agent.critic_neighbour_actions=true]
  plain_ddpg:
    about: "plain DDPG: one critic, actor every update, no target smoothing, no policy average"
    set: [agent.twin_critics=false, agent.policy_delay=1, agent.target_noise_sigma=0.0, agent.policy_average=0.0]
