"""Configs: YAML -> frozen typed dataclasses; every bad key or value is named."""

from __future__ import annotations

import dataclasses

import pytest

from uavdef_jax.config import (
    Config,
    ConfigError,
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
    assert (agent.target_sliding_factor, agent.noise_sigma_init, agent.noise_decay) == (
        0.2, 1.5, 0.9995)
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
