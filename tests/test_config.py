"""Configs: YAML -> frozen typed dataclasses; every bad key or value is named."""

from __future__ import annotations

import dataclasses

import pytest

from uavdef_jax.config import (
    Config,
    ConfigError,
    LearningBudgetWarning,
    config_from_dict,
    config_to_dict,
    load_config,
    save_config,
)

CONFIGS = ("configs/paper.yaml", "configs/default.yaml", "configs/hard.yaml")


@pytest.mark.parametrize("path", CONFIGS)
def test_shipped_configs_load_and_round_trip(path, tmp_path):
    config = load_config(path)
    save_config(config, tmp_path / "config.yaml")
    assert load_config(tmp_path / "config.yaml") == config


def test_paper_config_is_the_paper_s_ddpg():
    config = load_config("configs/paper.yaml")
    agent, replay = config.agent, config.replay
    assert agent.actor_hidden == (100, 100, 300, 100, 10)
    assert agent.critic_hidden == (100, 300, 100, 10)
    assert (agent.critic_output, agent.optimizer) == ("tanh", "rmsprop")
    assert agent.target_sliding_factor == 0.2
    assert agent.noise_sigma_min == agent.noise_sigma_max == 0.75  # N(0, 1.5^2) on a_par
    assert replay.kind == "prioritised" and replay.staging
    assert dict(config.env.params) == {} and config.env.num_uavs == 5


def test_config_is_frozen():
    config = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.agent.gamma = 0.5


def test_overrides_are_parsed_as_yaml_and_typed():
    config = load_config("configs/paper.yaml", [
        "agent.gamma=0.95", "agent.actor_lr=3e-4", "agent.actor_hidden=[64, 64]",
        "replay.staging=false", "env.params.attack_radius=2.5", "train.num_envs=16"])
    assert config.agent.gamma == 0.95 and config.agent.actor_lr == pytest.approx(3e-4)
    assert config.agent.actor_hidden == (64, 64) and config.replay.staging is False
    assert config.env.make_params().attack_radius == 2.5 and config.train.num_envs == 16


@pytest.mark.parametrize(("raw", "named"), [
    ({"agent": {"gama": 0.9}}, "agent.gama"),
    ({"agents": {}}, "agents"),
    ({"agent": {"gamma": 1.5}}, "agent.gamma"),
    ({"agent": {"gamma": "high"}}, "agent.gamma"),
    ({"agent": {"critic_output": "relu"}}, "agent.critic_output"),
    ({"agent": {"optimizer": "lion"}}, "agent.optimizer"),
    ({"agent": {"actor_hidden": [100, 0]}}, "agent.actor_hidden"),
    ({"agent": {"actor_lr": float("nan")}}, "agent.actor_lr"),
    ({"agent": {"n_step": 0}}, "agent.n_step"),
    ({"agent": {"critic_bins": 1, "critic_output": "linear"}}, "agent.critic_bins"),
    ({"agent": {"critic_bins": -3}}, "agent.critic_bins"),
    ({"agent": {"critic_bins": 51, "critic_output": "linear", "critic_v_min": 1.0,
                "critic_v_max": 1.0}}, "agent.critic_v_min"),
    ({"agent": {"critic_bins": 51, "critic_output": "tanh"}}, "agent.critic_output"),
    ({"agent": {"noise_sigma_min": 0.5, "noise_sigma_max": 0.2}}, "agent.noise_sigma_min"),
    ({"agent": {"noise_final_fraction": 1.5}}, "agent.noise_final_fraction"),
    ({"agent": {"noise_correlation": 1.0}}, "agent.noise_correlation"),
    ({"agent": {"noise_correlation": -0.1}}, "agent.noise_correlation"),
    ({"agent": {"observation_features": "polar"}}, "agent.observation_features"),
    ({"agent": {"observation_features": "body_frame"},
      "env": {"params": {"observation_mode": "egocentric"}}}, "agent.observation_features"),
    ({"agent": {"critic_neighbour_actions": True, "observation_features": "raw"},
      "env": {"params": {"observation_mode": "egocentric"}}}, "agent.critic_neighbour_actions"),
    ({"agent": {"critic_neighbour_actions": True},
      "env": {"params": {"num_neighbours": 0}}}, "agent.critic_neighbour_actions"),
    ({"train": {"replay_ratio": -1}}, "train.replay_ratio"),
    ({"train": {"num_chunks": 0}}, "train.num_chunks"),
    ({"train": {"updates_per_iteration": 1}}, "train.updates_per_iteration"),
    ({"replay": {"kind": "ring"}}, "replay.kind"),
    ({"replay": {"staging": "yes"}}, "replay.staging"),
    ({"replay": {"staging_keep_fraction": 0.0}}, "replay.staging_keep_fraction"),
    ({"replay": {"capacity": 100}}, "replay.capacity"),
    ({"train": {"num_envs": 0}}, "train.num_envs"),
    ({"train": {"num_envs": 2.5}}, "train.num_envs"),
    ({"train": {"total_env_steps": 10}}, "train.total_env_steps"),
    ({"train": {"warmup_env_steps": 10**9}}, "train.warmup_env_steps"),
    ({"env": {"num_uavs": 100}}, "num_uavs"),
    ({"env": {"params": {"attack_radius": -1}}}, "attack_radius"),
    ({"env": {"params": {"no_such_field": 1}}}, "no_such_field"),
])
def test_bad_values_raise_an_error_naming_them(raw, named):
    with pytest.raises(ConfigError, match=named):
        config_from_dict(raw)


@pytest.mark.parametrize("override", ["agent.gamma", "gamma=0.9", "nosection.key=1",
                                      "agent.gamma=[1,", ".gamma=1"])
def test_malformed_overrides_are_rejected(override):
    with pytest.raises(ConfigError, match="override"):
        load_config("configs/paper.yaml", [override])


def test_missing_or_broken_config_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("agent: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(tmp_path / "list.yaml")


def test_dict_round_trip_preserves_everything():
    config = load_config("configs/default.yaml")
    assert config_from_dict(config_to_dict(config)) == config


def test_the_replay_ratio_fixes_the_number_of_updates_whatever_num_envs():
    def budget(num_envs):
        config = load_config("configs/default.yaml", [f"train.num_envs={num_envs}"])
        return config.num_updates, config.effective_replay_ratio

    (updates_64, ratio_64), (updates_4096, ratio_4096) = budget(64), budget(4096)
    assert ratio_64 == ratio_4096 == pytest.approx(load_config(
        "configs/default.yaml").train.replay_ratio)
    assert updates_64 == pytest.approx(updates_4096, rel=0.01)


def test_two_num_envs_with_the_same_ratio_see_the_same_schedules():
    from uavdef_jax.training.program import make_trainer

    def schedules(num_envs, fraction):
        config = load_config("configs/default.yaml", [
            f"train.num_envs={num_envs}", "agent.noise_final_fraction=0.2",
            "agent.policy_average=0.99", "replay.kind=prioritised"])
        return make_trainer(config).schedules(fraction)

    for fraction in (0.0, 0.3, 0.75, 1.0):
        small, large = schedules(64, fraction), schedules(1024, fraction)
        assert small.keys() == large.keys()
        for name in small:
            assert small[name] == pytest.approx(large[name], rel=0.02, abs=1e-3), (name, fraction)
    end = schedules(1024, 1.0)
    assert end["critic_lr"] == pytest.approx(1e-4) and end["actor_lr"] == pytest.approx(1e-5)
    assert end["noise_multiplier"] == pytest.approx(0.2) and end["per_beta"] == 1.0


def test_a_budget_that_cannot_learn_is_warned_about_with_its_fix():
    with pytest.warns(LearningBudgetWarning, match="train.replay_ratio"):
        load_config("configs/default.yaml", ["train.total_env_steps=300000"])
    with pytest.warns(LearningBudgetWarning, match="agent.policy_average"):
        load_config("configs/default.yaml", ["train.total_env_steps=1000000",
                                             "agent.policy_average=0.9999"])
    with pytest.warns(LearningBudgetWarning, match="runs as"):
        load_config("configs/default.yaml", ["train.num_envs=48"])


@pytest.mark.parametrize("path", CONFIGS)
def test_shipped_configs_have_a_budget_that_can_learn(path, recwarn):
    load_config(path)
    assert not [w for w in recwarn if issubclass(w.category, LearningBudgetWarning)]
