"""The scenario registry: pinned parameters, `make("<name>")`, configs and command lines."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import pytest

import uavdef_jax
from uavdef_jax import rollout
from uavdef_jax.config import (
    ConfigError,
    EnvConfig,
    computation_dict,
    config_from_dict,
    load_config,
)
from uavdef_jax.evaluation.policies import evaluation_params
from uavdef_jax.experiments import scenarios as scenario_table
from uavdef_jax.scenarios import SCENARIOS, get_scenario, resolve_params

ROOT = Path(__file__).resolve().parents[1]

# Every registered scenario as it was registered: its swarm size, its overrides, and a
# fingerprint of all its resolved EnvParams (so a change of MODEL.md's defaults shows too).
# A scenario never changes under its name: register the change under the next version.
PINNED = {
    "paper-5uav-v1": (5, {}),
    "fast-enemy-5uav-v1": (5, {"enemy_speed": 17.5}),
    "noisy-3uav-v1": (3, {"detection_noise_ratio": 0.1}),
    "close-spawn-3uav-v1": (3, {"enemy_spawn_low": (50.0, 50.0),
                                "enemy_spawn_high": (60.0, 60.0)}),
    "sparse-kill-30uav-v1": (30, {"num_neighbours": 1, "attack_radius": 1.0,
                                  "kill_prob_max": 0.2}),
    "hard-3uav-v1": (3, {"attack_radius": 2.0, "kill_prob_max": 0.6}),
    "hard-2uav-v1": (2, {"attack_radius": 2.0, "kill_prob_max": 0.6}),
    "low-kill-3uav-v1": (3, {"attack_radius": 2.5, "kill_prob_max": 0.3}),
    "lone-1uav-v1": (1, {"attack_radius": 2.0, "kill_prob_max": 0.45}),
}
FINGERPRINTS = {
    "paper-5uav-v1": "51e307aad53c7c81",
    "fast-enemy-5uav-v1": "9f59ffad93ec8e97",
    "noisy-3uav-v1": "4a35ab22fa7a3361",
    "close-spawn-3uav-v1": "6bd4e3c27aa95780",
    "sparse-kill-30uav-v1": "d3f784df31b60ee5",
    "hard-3uav-v1": "b873e35e8561f0a4",
    "hard-2uav-v1": "226e557eb845d43e",
    "low-kill-3uav-v1": "8e0b5c6c42d0f9a4",
    "lone-1uav-v1": "d90a3eaea9d16280",
}


def fingerprint(params) -> str:
    """sha256 (16 hex digits) of every EnvParams field's value, as canonical JSON."""
    values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    text = json.dumps(values, sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def test_every_scenario_keeps_its_pinned_parameters():
    assert list(SCENARIOS) == list(PINNED)
    for name, (num_uavs, overrides) in PINNED.items():
        scenario = SCENARIOS[name]
        assert (scenario.num_uavs, dict(scenario.overrides)) == (num_uavs, overrides), name
        assert fingerprint(scenario.make_params()) == FINGERPRINTS[name], name
        assert name.rsplit("-v", 1)[1].isdigit() and scenario.hard_because


def test_scenarios_are_read_only():
    with pytest.raises(TypeError):
        SCENARIOS["hard-3uav-v1"].overrides["attack_radius"] = 3.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        SCENARIOS["hard-3uav-v1"].num_uavs = 5


def test_make_builds_a_scenario_by_name_with_overrides_on_top():
    _, params = uavdef_jax.make("hard-3uav-v1")
    assert (params.num_uavs, params.attack_radius, params.kill_prob_max) == (3, 2.0, 0.6)
    _, params = uavdef_jax.make("hard-3uav-v1", kill_prob_max=0.5, dt=0.05)
    assert (params.kill_prob_max, params.dt, params.attack_radius) == (0.5, 0.05, 2.0)
    _, default = uavdef_jax.make(5)
    _, paper = uavdef_jax.make("paper-5uav-v1")
    assert fingerprint(default) == fingerprint(paper)
    assert get_scenario("hard-3uav-v1").make_params(7).num_uavs == 7


def test_unknown_scenarios_and_bad_overrides_are_named():
    with pytest.raises(ValueError, match=r"unknown scenario 'hard-3uav'.*hard-3uav-v1"):
        uavdef_jax.make("hard-3uav")
    with pytest.raises(ValueError, match="choose from"):
        get_scenario("zzz")
    with pytest.raises(ValueError, match="attack_radius"):
        uavdef_jax.make("hard-3uav-v1", attack_radius=9.0)
    with pytest.raises(ValueError, match=r"num_uavs=5 contradicts scenario 'hard-3uav-v1'"):
        resolve_params("hard-3uav-v1", 5)
    assert resolve_params(None, 2).num_uavs == 2 and resolve_params(None).num_uavs == 5


def test_configs_name_a_scenario_with_params_on_top():
    config = config_from_dict({"env": {"scenario": "hard-3uav-v1",
                                       "params": {"kill_prob_max": 0.5}}})
    assert config.env.num_uavs == 3
    params = config.env.make_params()
    assert (params.attack_radius, params.kill_prob_max) == (2.0, 0.5)
    hard = load_config(ROOT / "configs/hard.yaml")
    assert hard.env.scenario == "hard-3uav-v1" and hard.env.num_uavs == 3
    assert hard.env.make_params().kill_prob_max == 0.6


@pytest.mark.parametrize("env, message", [
    ({"scenario": "hard3"}, r"env.scenario: unknown scenario 'hard3'"),
    ({"scenario": "hard-3uav-v1", "num_uavs": 5}, r"env.num_uavs=5 contradicts"),
    ({"scenario": 3}, r"env.scenario=3 is invalid: expected a string"),
    ({"scenario": "hard-3uav-v1", "params": {"attack_radius": 9}}, r"attack_radius"),
])
def test_bad_scenarios_in_a_config_are_named(env, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict({"env": env})


def test_runs_saved_before_scenarios_existed_still_compare_equal():
    config = load_config(ROOT / "configs/default.yaml")
    saved = computation_dict(config)
    assert "scenario" not in saved["env"]
    with_scenario = config_from_dict({"env": {"scenario": "paper-5uav-v1"}})
    assert computation_dict(with_scenario)["env"]["scenario"] == "paper-5uav-v1"


def test_evaluation_refuses_a_scenario_the_policy_cannot_read():
    trained = EnvConfig(num_uavs=5)
    assert evaluation_params(trained, "hard-3uav-v1").num_uavs == 3
    assert evaluation_params(trained, "hard-3uav-v1", 4).num_uavs == 4
    assert evaluation_params(trained).num_uavs == 5
    with pytest.raises(ValueError, match=r"num_neighbours 3 \(trained\) vs 1"):
        evaluation_params(trained, "sparse-kill-30uav-v1")


def test_rollout_cli_plays_a_scenario_and_refuses_a_contradiction(capsys):
    assert rollout.main(["--policy", "random", "--scenario", "lone-1uav-v1",
                         "--episodes", "8", "--set", "max_steps=5"]) == 0
    assert "timeout 8" in capsys.readouterr().out
    assert rollout.main(["--scenario", "lone-1uav-v1", "--num-uavs", "3"]) == 2
    assert "contradicts scenario 'lone-1uav-v1'" in capsys.readouterr().err
    assert rollout.main(["--scenario", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err


def test_the_scenario_table_is_generated_from_its_json():
    result = json.loads((ROOT / "docs/scenarios.json").read_text())
    assert list(result["scenarios"]) == list(SCENARIOS)
    assert (ROOT / "docs/scenarios.md").read_text() == scenario_table.format_table(result)
    intercept = [row["baselines"]["intercept"]["success_rate"]
                 for row in result["scenarios"].values()]
    assert result["episodes"] >= 10000
    assert max(intercept) >= 0.99 and min(intercept) <= 0.30


def test_evaluate_plays_a_trained_policy_in_a_scenario(tmp_path):
    from uavdef_jax.evaluation.run import evaluate_run

    result = evaluate_run(None, checkpoint=ROOT / "pretrained/default-5uav", episodes=8,
                          figures=False, baselines=[], out_dir=tmp_path,
                          scenario="lone-1uav-v1")
    assert (result["scenario"], result["num_uavs"], result["train_num_uavs"]) == (
        "lone-1uav-v1", 1, 5)
    saved = json.loads((tmp_path / "eval_lone-1uav-v1.json").read_text())
    assert saved["learned"]["episodes"] == 8 and saved["scenario"] == "lone-1uav-v1"
    with pytest.raises(ValueError, match="cannot play scenario 'sparse-kill-30uav-v1'"):
        evaluate_run(None, checkpoint=ROOT / "pretrained/default-5uav", episodes=8,
                     figures=False, baselines=[], out_dir=tmp_path,
                     scenario="sparse-kill-30uav-v1")
