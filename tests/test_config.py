"""Configs: YAML -> frozen typed dataclasses; every bad key or value is named."""

from __future__ import annotations

import dataclasses
import time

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

CONFIGS = ("configs/paper.yaml", "configs/default.yaml", "configs/hard.yaml",
           "configs/generalist.yaml")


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


NUMBERS_THE_ARRAYS_CANNOT_HOLD = [
    ({"train": {"seed": 2**32}}, "train.seed=4294967296 is invalid: expected an integer in "
     "[0, 2**32) (JAX keeps a seed's low 32 bits, so a larger seed would repeat a smaller "
     "one's draws)"),
    ({"train": {"seed": -1}}, "train.seed=-1 is invalid: expected an integer in [0, 2**32)"),
    ({"replay": {"mu": 1e39}}, "replay.mu=1e+39 is invalid: expected a finite float32 number, "
     "|x| <= 3.4e38"),
    ({"agent": {"actor_lr": "1e39"}}, "agent.actor_lr='1e39' is invalid: expected a finite "
     "float32 number"),
    ({"agent": {"critic_lr": 10**400}}, "agent.critic_lr=<an integer of 401 digits> is "
     "invalid: expected a finite float32 number"),
    ({"replay": {"priority_eps": 1e-50}}, "replay.priority_eps=1e-50 is invalid: expected 0 "
     "or a float32 number, |x| >= 1.4e-45 (smaller ones round to 0)"),
    ({"agent": {"gamma": True}}, "agent.gamma=True is invalid: expected a number"),
    ({"train": {"num_envs": 2**20 + 1}}, "train.num_envs=1048577 is invalid: must be <= 1048576"),
    ({"replay": {"capacity": 2**31}}, "replay.capacity=2147483648 is invalid: must be <= "
     "1073741824"),
    ({"replay": {"batch_size": 10**30}}, "replay.batch_size=1000000000000000000000000000000 is "
     "invalid: must be <= 1048576"),
    ({"agent": {"critic_hidden": [16, 2**17]}}, "agent.critic_hidden=[16, 131072] is invalid: "
     "must be <= 65536"),
    ({"agent": {"n_step": 1001}}, "agent.n_step=1001 is invalid: must be <= 1000"),
    ({"train": {"total_env_steps": 2**51}}, "train.total_env_steps=2251799813685248 is "
     "invalid: must be <= 1125899906842624"),
    ({"train": {"keep_checkpoints": 10**5000}}, "train.keep_checkpoints=<an integer of 5001 "
     "digits> is invalid: must be <= 1000"),
    ({"train": {"num_envs": 1, "total_env_steps": 2**40, "warmup_env_steps": 0}},
     "train.total_env_steps=1099511627776 is invalid: it makes 1099511627776 iterations of "
     "num_envs * steps_per_iteration = 1 env steps, more than the int32 iteration counter "
     "holds (2147483647)"),
    ({"train": {"num_envs": 2**20, "steps_per_iteration": 2**12, "total_env_steps": 2**40}},
     "train.num_envs=1048576 is invalid: an iteration collects num_envs * "
     "steps_per_iteration * num_uavs = 21474836480 transitions, more than an int32 count "
     "holds (2147483647)"),
    ({"train": {"replay_ratio": 1e30}}, "train.replay_ratio=1e+30 is invalid: the run would "
     "do"),
]


@pytest.mark.parametrize(("raw", "message"), NUMBERS_THE_ARRAYS_CANNOT_HOLD,
                         ids=[str(i) for i in range(len(NUMBERS_THE_ARRAYS_CANNOT_HOLD))])
def test_numbers_the_arrays_cannot_hold_are_refused(raw, message):
    with pytest.raises(ConfigError) as error:
        config_from_dict(raw)
    assert str(error.value).startswith(message)
    assert len(str(error.value)) < 300


@pytest.mark.parametrize(("raw", "message"), [
    ({"agent": [1, 2]}, "section 'agent' must be a mapping, got [1, 2]"),
    ({1: {}, "x": {}}, "unknown section(s) ['x', 1]; known sections:"),
    ({"agent": {1: 2, "x": 3}}, "unknown key(s) ['agent.x', 1]; known keys of 'agent':"),
    ({"agent": {"optimizer": ["adam"]}}, "agent.optimizer=['adam'] is invalid: choose one of"),
    ({"env": {"params": {"dt": True}}}, "env.params: EnvParams.dt=True is invalid: allowed a "
     "number (not a boolean)"),
    ({"env": {"params": {"observation_mode": 3}}}, "env.params: EnvParams.observation_mode=3 "
     "is invalid: allowed a string"),
    ({"env": {"params": {"dt": 0.1, 7: 1}}}, "env.params: unknown EnvParams field(s) [7] "
     "(num_uavs is given on its own"),
    ({"agent": {"gamma": "x" * 10**6}}, "agent.gamma='xxxxx"),
])
def test_keys_and_values_of_any_type_are_named_in_a_short_message(raw, message):
    with pytest.raises(ConfigError) as error:
        config_from_dict(raw)
    assert str(error.value).startswith(message)
    assert len(str(error.value)) < 1000  # the lists of known keys are the longest part


def test_env_params_take_yaml_1_1_exponents_as_numbers_and_store_their_types(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("env:\n  params: {dt: 5e-2, attack_radius: 2, target_velocity: [1, 1.0e-1]}\n")
    config = load_config(path)
    assert dict(config.env.params) == {"dt": 0.05, "attack_radius": 2.0,
                                       "target_velocity": (1.0, 0.1)}
    assert all(isinstance(v, float) for v in [config.env.params["attack_radius"],
                                              *config.env.params["target_velocity"]])
    assert config.env.make_params().dt == 0.05
    save_config(config, tmp_path / "saved.yaml")
    assert load_config(tmp_path / "saved.yaml") == config
    path.write_text("env:\n  params: {dt: yes}\n")
    with pytest.raises(ConfigError, match=r"EnvParams\.dt=True is invalid"):
        load_config(path)


def _billion_laughs(levels: int = 9) -> str:
    """A YAML document of 10 ** levels values once its aliases are expanded (a few hundred
    bytes as text)."""
    lines = ["l0: &l0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 10) + "]" for i in range(1, levels)]
    return "\n".join(lines) + f"\nagent: {{gamma: *l{levels - 1}}}\n"


@pytest.mark.parametrize(("text", "message"), [
    ("train: {seed: " + "9" * 5000 + "}\n", "holds a value that PyYAML cannot convert (Exceeds "
     "the limit (4300 digits) for integer string conversion"),
    ("agent: {gamma: 2001-13-01}\n", "holds a value that PyYAML cannot convert (month must be "
     "in 1..12)"),
    (_billion_laughs(), "holds more than 5000 values (keys, values and list items, an alias "
     "counted each time it is used)"),
    ("a: &a [*a]\nagent: {gamma: *a}\n", "nests values more than 20 levels deep"),
    ("agent: {gamma: " + "[" * 100000 + "]" * 100000 + "}\n", "nests values more than 20 "
     "levels deep (reading stopped at line 1)"),
    ("agent:\n" + "".join(f"  k{i}: {i}\n" for i in range(6000)), "holds more than 5000 "
     "values (reading stopped at line 2500)"),
])
def test_yaml_that_cannot_be_read_or_expands_is_refused_quickly(tmp_path, text, message):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    start = time.perf_counter()
    with pytest.raises(ConfigError) as error:
        load_config(path)
    assert time.perf_counter() - start < 5  # expanded, the laughs are 10**9 values
    assert str(error.value).startswith(f"config {str(path)!r} {message}")
    assert len(str(error.value)) < 300


def test_files_too_large_or_not_text_and_bad_override_values_are_refused(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("# " + "x" * 2**18 + "\n")
    with pytest.raises(ConfigError, match=r"larger than 262144 bytes; a config file is a few kB"):
        load_config(path)
    path.write_bytes(b"agent: {gamma: \xff}\n")
    with pytest.raises(ConfigError, match=r"is not UTF-8 text \(invalid start byte at byte 15\)"):
        load_config(path)
    path.write_text("agent: 0.9\n")
    with pytest.raises(ConfigError, match=r"override 'agent.gamma=0.5': section 'agent' is 0.9, "
                                          r"not a mapping"):
        load_config(path, ["agent.gamma=0.5"])
    for section in ("abc", "[1, 2]", "7"):  # copying them raised ValueError or TypeError
        path.write_text(f"agent: {section}\n")
        with pytest.raises(ConfigError, match=r"section 'agent' must be a mapping, got "):
            load_config(path)
    path.write_text("")
    laughs = _billion_laughs().replace("\n", ", ").replace("agent: {gamma: ", "g: ")
    for value, message in [("9" * 5000, "the value holds a value that PyYAML cannot convert"),
                           ("{" + laughs.rstrip(", }") + "}", "the value holds more than 5000"),
                           ("[1,", "the value is not valid YAML")]:
        with pytest.raises(ConfigError) as error:
            load_config(path, [f"agent.gamma={value}"])
        assert error.value.args[0].startswith("override 'agent.gamma=")
        assert message in str(error.value) and len(str(error.value)) < 400


def test_short_repr_bounds_any_value():
    from uavdef_jax.checks import short_repr

    nested: list = []
    nested.append(nested)
    deep = [[[[[[[[1]]]]]]]]
    for value in ["x" * 10**6, 10**5000, nested, deep, {str(i): i for i in range(1000)},
                  list(range(10**5))]:
        text = short_repr(value)
        assert len(text) <= 80
    assert short_repr(10**5000) == "<an integer of 5001 digits>"
    assert short_repr("x" * 100).endswith("…") and short_repr([1, 2]) == "[1, 2]"


def _train_cli_error(argv, capsys) -> str:
    import train

    assert train.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


@pytest.mark.parametrize(("flags", "message"), [
    (["--seed", str(2**32)], "train.py: error: train.seed=4294967296 is invalid: expected an "
     "integer in [0, 2**32)"),
    (["--seeds", "0", str(2**32)], "train.py: error: seeds=[0, 4294967296] is invalid: give "
     "distinct seeds, each an integer in [0, 2**32)"),
    (["--set", "replay.mu=1e39"], "train.py: error: replay.mu='1e39' is invalid: expected a "
     "finite float32 number"),
    (["--set", "train.seed=" + "9" * 5000], "train.py: error: override 'train.seed=999"),
    (["--set", "env.params.dt=yes"], "train.py: error: env.params: EnvParams.dt=True is "
     "invalid: allowed a number (not a boolean)"),
    (["--num-envs", str(2**21)], "train.py: error: train.num_envs=2097152 is invalid: must be "
     "<= 1048576"),
])
def test_train_cli_refuses_what_the_arrays_cannot_hold_in_one_line(tmp_path, capsys, flags,
                                                                   message):
    err = _train_cli_error(["--run-dir", str(tmp_path / "run"), *flags], capsys)
    assert err.startswith(message)
    assert not (tmp_path / "run").exists()


def test_every_evaluation_seed_beyond_32_bits_is_refused(tmp_path, capsys):
    from uavdef_jax import evaluate, rollout
    from uavdef_jax.evaluation.keys import evaluation_keys
    from uavdef_jax.experiments import figures, sweep_eval

    runs = tmp_path / "runs"
    for main, argv, name in [
        (evaluate.main, ["--run-dir", str(runs), "--seed", str(2**32)], "uavdef-evaluate: seed"),
        (sweep_eval.main, ["--run-dir", str(runs), "--seed", "-1"], "uavdef-sweep-eval: seed"),
        (rollout.main, ["--seed", str(2**40), "--episodes", "1"], "uavdef-rollout: seed"),
        (figures.main, ["--sweep", str(runs), "--policy", str(runs), "--out", str(runs),
                        "--episode-seed", str(2**32)], "uavdef-figures: episode_seed"),
    ]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        command, name = name.split(": ")
        assert err.startswith(f"{command}: error: {name}=") and err.count("\n") == 1, err
        assert "is invalid: expected an integer in [0, 2**32)" in err
    assert not runs.exists()
    for seed in (2**32, -1, True, 1.0):
        with pytest.raises(ValueError, match=r"seed=.* is invalid: expected an integer"):
            evaluation_keys(seed)
