"""The privileged planner (`uavdef_jax.planner`): better than its heuristic, no worse with more
compute, blind to the episode's own draws, and its knobs and command-line flags."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax import evaluate, rollout
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.evaluation import evaluation_keys, rollouts
from uavdef_jax.evaluation.rollouts import as_outcomes, play_first_episodes_with_carry
from uavdef_jax.planner import (
    PlannerConfig,
    decide,
    plan_value,
    planner_actor,
    run_planner,
    run_privileged_heuristic,
    swarm_success,
)

PRETRAINED = Path(__file__).parents[1] / "pretrained" / "default-5uav"
# The test scenario: the hard one's kill model with 2 UAVs, where neither the heuristic
# nor a small planner is near 100%.
NUM_UAVS, OVERRIDES = 2, {"attack_radius": 2.0, "kill_prob_max": 0.6}
EPISODES = 256  # enough for a trend of a few points; the planner's episodes of seed 0
SMALL = PlannerConfig(num_samples=8, num_iterations=1, num_elites=4, horizon=20)
SMALL_FLAGS = ["--planner-samples", "8", "--planner-iterations", "1", "--planner-elites", "4",
               "--planner-horizon", "20"]
Z = 2.576  # two-sided 99%: a comparison below fails by chance once in 200 runs


@pytest.fixture(scope="module")
def params():
    return uavdef_jax.make(NUM_UAVS, **OVERRIDES)[1]


def planner_wins(params, config: PlannerConfig) -> np.ndarray:
    """[EPISODES] bool: the episodes of evaluation seed 0 (the commands') the planner wins."""
    outcomes, _ = run_planner(uavdef_jax.UAVDefenseEnv(), params, evaluation_keys(0)[0],
                              EPISODES, config)
    return outcomes.outcome == ENEMY_DESTROYED


def paired_tolerance(a: np.ndarray, b: np.ndarray) -> float:
    """Z standard deviations of the difference of wins of two policies on the same
    episodes (McNemar: only the episodes one wins and the other loses vary)."""
    return Z * math.sqrt(np.sum(a != b))


@pytest.fixture(scope="module")
def small_wins(params):
    return planner_wins(params, SMALL)


def test_the_planner_wins_more_episodes_than_the_heuristic_it_starts_from(
        params, small_wins):
    env = uavdef_jax.UAVDefenseEnv()
    key = evaluation_keys(0)[0]
    privileged = run_privileged_heuristic(env, params, key, EPISODES).outcome == ENEMY_DESTROYED
    observed = rollouts.run_episodes(env, uavdef_jax.baselines.intercept_policy, params, key,
                                     EPISODES).outcome == ENEMY_DESTROYED
    # More wins than the privileged heuristic beyond the noise of the paired difference.
    gain = small_wins.sum() - privileged.sum()
    assert gain > paired_tolerance(small_wins, privileged), (small_wins.sum(), privileged.sum())
    assert small_wins.sum() >= observed.sum(), (small_wins.sum(), observed.sum())


@pytest.mark.parametrize("more", [
    PlannerConfig(num_samples=32, num_iterations=1, num_elites=4, horizon=20),
    PlannerConfig(num_samples=8, num_iterations=1, num_elites=4, horizon=60),
], ids=["more_samples", "longer_horizon"])
def test_more_compute_does_not_lower_success_beyond_sampling_noise(params, small_wins, more):
    wins = planner_wins(params, more)
    assert wins.sum() >= small_wins.sum() - paired_tolerance(wins, small_wins), (
        wins.sum(), small_wins.sum())


def test_a_decision_is_at_least_as_good_as_the_heuristic_and_its_score_is_exact(params):
    """Per-UAV choice joins parts of different candidates: the joined plan's score must be
    what a joint rollout of it gives, and at least the heuristic's (a warm start)."""
    config = PlannerConfig(num_samples=8, num_iterations=2, num_elites=4, horizon=20)
    env = uavdef_jax.UAVDefenseEnv()
    _, states = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.key(3), 8), params)
    done = jnp.zeros(8, bool)

    @jax.jit
    def check(keys):
        zero = jnp.zeros((8, config.num_blocks, NUM_UAVS, 2))
        plans, scores, steps = jax.vmap(decide, (0, 0, 0, 0, None, None))(
            keys, states, done, zero, params, config)
        value = jax.vmap(plan_value, (0, 0, 0, 0, None, None))
        joint, _ = value(states, done, plans, keys, params, config)
        heuristic, _ = value(states, done, zero, keys, params, config)
        return scores, swarm_success(joint, config), swarm_success(heuristic, config), steps

    scores, joint, heuristic, steps = check(jax.random.split(jax.random.key(4), 8))
    np.testing.assert_allclose(scores, joint, atol=1e-5)
    assert np.all(scores >= heuristic - 1e-6) and np.mean(scores - heuristic) > 0.02
    assert np.all(steps > config.candidates_per_decision())


def test_decisions_never_depend_on_the_episodes_own_draws(params, monkeypatch):
    """Play the same episodes twice, the second time with other env draws (other kills,
    other detection noise): the planner's actions must agree on every cycle both runs are
    still in play. A planner that read the true future draws would steer differently."""
    config, episodes, cycles = SMALL, 16, 120
    env = uavdef_jax.UAVDefenseEnv()

    def play():
        act, carry = planner_actor(params, episodes, config)

        def recording(key, obs, state, done, carry):
            inner, history = carry
            action, inner = act(key, obs, state, done, inner)
            return action, (inner, history.at[jnp.minimum(inner[1] - 1, cycles - 1)].set(action))

        history = jnp.zeros((cycles, episodes, NUM_UAVS, 2))
        raw, (_, history) = jax.jit(lambda key: play_first_episodes_with_carry(
            env, recording, params, key, episodes, (carry, history)))(jax.random.key(9))
        return as_outcomes(raw, params), np.asarray(history)

    outcomes, history = play()
    draws = rollouts.sample_step_draws
    monkeypatch.setattr(rollouts, "sample_step_draws",
                        lambda key, p: draws(jax.random.fold_in(key, 1), p))
    other_outcomes, other_history = play()
    assert np.any(outcomes.length != other_outcomes.length)  # the futures did differ
    both = np.minimum(outcomes.length, other_outcomes.length)
    for episode, length in enumerate(both):
        np.testing.assert_array_equal(history[:length, episode], other_history[:length, episode])


@pytest.mark.parametrize(("knobs", "name"), [
    ({"num_samples": 1}, "num_samples"), ({"num_iterations": 0}, "num_iterations"),
    ({"num_elites": 65}, "num_elites"), ({"horizon": 45}, "horizon"),
    ({"block_cycles": 0}, "block_cycles"), ({"replan_every": 15}, "replan_every"),
    ({"replan_every": 90}, "replan_every"), ({"num_futures": -1}, "num_futures"),
    ({"num_samples": 8.0}, "num_samples"), ({"per_uav": 1}, "per_uav"),
    ({"init_std": 0.0}, "init_std"), ({"max_offset": math.inf}, "max_offset"),
    ({"init_std": True}, "init_std"),
])
def test_bad_knobs_are_value_errors_naming_the_knob(knobs, name):
    with pytest.raises(ValueError, match=f"PlannerConfig.{name}="):
        PlannerConfig(**knobs)


def test_rollout_cli_runs_the_planner_labelled_privileged(params, small_wins, tmp_path, capsys):
    out = tmp_path / "planner.json"
    argv = ["--policy", "planner", "--num-uavs", str(NUM_UAVS), "--episodes", str(EPISODES),
            "--json", str(out), *SMALL_FLAGS]
    argv += [f"--set={name}={value}" for name, value in OVERRIDES.items()]
    assert rollout.main(argv) == 0
    printed = capsys.readouterr().out
    assert "policy planner (privileged)" in printed and "PRIVILEGED" in printed
    written = json.loads(out.read_text())
    assert written["privileged"] is True and written["planner"]["num_samples"] == 8
    assert written["outcomes"]["enemy_destroyed"] == small_wins.sum()  # the same episodes
    compute = written["compute"]
    assert compute["candidates_per_decision"] == 8 and compute["decisions"] > EPISODES
    assert compute["env_steps_per_decision"] > 8 and compute["seconds_per_decision"] > 0


@pytest.mark.parametrize(("argv", "message"), [
    (["--policy", "intercept", "--planner-samples", "4"], "--planner-samples"),
    (["--policy", "planner", "--planner-horizon", "45"], "PlannerConfig.horizon=45"),
    (["--policy", "planner", "--planner-elites", "100"], "PlannerConfig.num_elites=100"),
    (["--policy", "planner", "--plot", "x.png"], "--plot"),
])
def test_rollout_cli_reports_bad_planner_flags(argv, message, capsys):
    assert rollout.main([*argv, "--episodes", "4"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("uavdef-rollout: error: ")
    assert message in lines[0]


def test_rollout_cli_rejects_a_malformed_planner_flag():
    with pytest.raises(SystemExit) as exit_info:
        rollout.main(["--policy", "planner", "--planner-samples", "many"])
    assert exit_info.value.code == 2


def test_evaluate_compares_with_the_planner_labelled_privileged(tmp_path, capsys):
    code = evaluate.main(["--checkpoint", str(PRETRAINED), "--num-uavs", str(NUM_UAVS),
                          "--episodes", "16", "--no-figures", "--baselines", "intercept",
                          "planner", "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    assert "planner (privileged) " in printed and "PRIVILEGED" in printed
    written = json.loads((tmp_path / "eval.json").read_text())
    assert set(written["baselines"]) == set(written["comparison"]) == {"intercept", "planner"}
    planner = written["baselines"]["planner"]
    assert planner["privileged"] is True and "privileged" not in written["baselines"]["intercept"]
    laws = {name: s["episodes"] for name, s in written["learned"]["per_guidance"].items()}
    assert {name: s["episodes"] for name, s in planner["per_guidance"].items()} == laws
