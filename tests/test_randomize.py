"""Domain randomisation: per-slot params drawn at every reset, inside the declared ranges."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from test_sweep import BASE, TIMING_COLUMNS

import uavdef_jax
from uavdef_jax.baselines import get_policy
from uavdef_jax.config import ConfigError, config_from_dict, load_config, save_config
from uavdef_jax.env.randomize import RandomizedEnv, make_env
from uavdef_jax.scenarios import SCENARIOS
from uavdef_jax.training.runner import run_training

pytestmark = pytest.mark.filterwarnings("ignore::uavdef_jax.config.LearningBudgetWarning")

SLOTS, CYCLES = 32, 160
WIDE = {"enemy_speed": {"uniform": [8.0, 17.5]}, "kill_prob_max": {"uniform": [0.5, 0.85]},
        "attack_cooldown": {"choice": [2, 4]},
        "enemy_spawn_high": {"uniform": [[80, 80], [90, 90]]}}
ZERO_WIDTH = {"enemy_speed": {"uniform": [10.5, 10.5]}, "attack_cooldown": {"choice": [3]},
              "enemy_spawn_low": {"choice": [[70, 70]]}}


def _play(env, params):
    """The intercept heuristic in `SLOTS` auto-resetting env slots for `CYCLES` cycles:
    per cycle the step's outputs and the slots' drawn values (empty without them)."""
    policy = get_policy("intercept")

    def play(key):
        obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(key, SLOTS), params)

        def cycle(carry, cycle_key):
            obs, state = carry
            act_key, step_key = jax.random.split(cycle_key)
            action = jax.vmap(policy, (0, 0, None))(jax.random.split(act_key, SLOTS), obs,
                                                    params)
            obs, state, reward, terminated, truncated, info = jax.vmap(
                env.step, (0, 0, 0, None))(jax.random.split(step_key, SLOTS), state, action,
                                           params)
            outputs = (obs, reward, terminated, truncated, info["outcome"],
                       info["final_observation"])
            return (obs, state), (outputs, getattr(state, "values", {}))

        return jax.lax.scan(cycle, (obs, state), jax.random.split(key, CYCLES))[1]

    return jax.device_get(jax.jit(play)(jax.random.key(3)))


def test_each_slot_draws_its_own_values_inside_the_ranges_at_every_reset():
    _, params = uavdef_jax.make(3)
    (_, _, terminated, truncated, _, _), values = _play(make_env(WIDE), params)
    speed = values["enemy_speed"]  # [cycles, slots]
    assert speed.min() >= 8.0 and speed.max() <= 17.5
    assert len(np.unique(speed[0])) == SLOTS  # every slot its own draw
    assert set(np.unique(values["attack_cooldown"])) == {2, 4}
    high = values["enemy_spawn_high"]
    assert (high >= 80).all() and (high <= 90).all()
    assert not np.array_equal(high[..., 0], high[..., 1])  # each axis drawn on its own
    done = terminated | truncated
    changed = np.diff(speed, axis=0) != 0
    assert changed.any() and not (changed & ~done[1:]).any()  # new values only at a reset


EXACT_CHECK = """
import sys
sys.path.insert(0, {tests!r})
import numpy as np
import uavdef_jax
from test_randomize import ZERO_WIDTH, _play
from uavdef_jax.env.randomize import make_env
env, params = uavdef_jax.make(3)
fixed, _ = _play(env, params)
randomized, _ = _play(make_env(ZERO_WIDTH), params)
for a, b in zip(fixed, randomized, strict=True):
    np.testing.assert_array_equal(a, b)
print("ended", int((fixed[4] > 0).sum()))
"""


def test_a_range_of_zero_width_equals_the_fixed_env_exactly(default_compile):
    """Bit for bit as users compile (a subprocess without the suite's compile flags,
    under which two programs of the same arithmetic may round differently)."""
    result = subprocess.run([sys.executable, "-c", EXACT_CHECK.format(
        tests=str(Path(__file__).parent))], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert int(result.stdout.split()[-1]) > SLOTS  # episodes ended and reset along the way


def test_a_range_too_narrow_for_float32_plays_the_fixed_env_s_episodes():
    """The randomised step (values drawn and traced, a program of its own) with every
    draw equal to the fixed value: the same episodes, up to the rounding of its
    arithmetic."""
    env, params = uavdef_jax.make(3)
    fixed, _ = _play(env, params)
    drawn, values = _play(make_env({"enemy_speed": {"uniform": [10.5, 10.5 + 1e-9]}}), params)
    assert (values["enemy_speed"] == np.float32(10.5)).all()
    for name, a, b in zip(("obs", "reward", "terminated", "truncated", "outcome",
                           "final_observation"), fixed, drawn, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4, err_msg=name)


def _config(randomize, **train):
    raw = {**BASE, "env": {"randomize": randomize},
           "train": {**BASE["train"], "checkpoint_every_chunks": 1, **train}}
    return config_from_dict(raw)


def _learning(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                for row in csv.DictReader(handle)]


def test_a_zero_width_training_run_equals_the_fixed_one_and_a_resume_is_exact(tmp_path):
    fixed = _config({})
    zero = _config(ZERO_WIDTH)
    assert isinstance(make_env(zero.env.randomize), RandomizedEnv)
    run_training(fixed, tmp_path / "fixed", progress=False)
    run_training(zero, tmp_path / "zero", progress=False)
    assert _learning(tmp_path / "zero") == _learning(tmp_path / "fixed")
    wide = _config(WIDE)
    run_training(wide, tmp_path / "wide", progress=False)
    resumed = shutil.copytree(tmp_path / "wide", tmp_path / "resumed")
    shutil.rmtree(resumed / "checkpoints" / "2")
    text = (resumed / "metrics.csv").read_text().splitlines(keepends=True)
    (resumed / "metrics.csv").write_text("".join(text[:2]))
    state = run_training(wide, resumed, resume=True, progress=False).state
    assert _learning(resumed) == _learning(tmp_path / "wide")
    assert _learning(tmp_path / "wide") != _learning(tmp_path / "fixed")
    speeds = np.asarray(state.env_state.values["enemy_speed"])
    assert speeds.shape == (8,) and speeds.min() >= 8.0 and speeds.max() <= 17.5


def test_a_config_with_randomize_saves_and_loads_back(tmp_path):
    config = _config(WIDE)
    save_config(config, tmp_path / "config.yaml")
    assert load_config(tmp_path / "config.yaml") == config


@pytest.mark.parametrize(("randomize", "message"), [
    ({"num_uavs": {"choice": [3, 5]}}, "not a traced EnvParams field"),
    ({"num_neighbours": {"choice": [1, 3]}}, "not a traced EnvParams field"),
    ({"accel_normal_max": {"uniform": [0.5, 1.0]}}, "the learner scales its actions by it"),
    ({"max_steps": {"uniform": [100, 400]}}, "max_steps is an integer field"),
    ({"enemy_speed": {"uniform": [12.0, 11.0]}}, "expected low <= high"),
    ({"enemy_speed": {"normal": [12.0, 1.0]}}, "expected {uniform: [low, high]}"),
    ({"enemy_speed": {"uniform": [11.0]}}, "expected [low, high]"),
    ({"enemy_speed": {"choice": []}}, "expected a non-empty list"),
    ({"enemy_speed": {"choice": ["fast"]}}, "EnvParams.enemy_speed='fast' is invalid"),
    ({"kill_prob_max": {"uniform": [0.05, 0.85]}}, "gives invalid params"),
    ({"enemy_spawn_low": {"choice": [[70, 70], [95, 95]]}}, "gives invalid params"),
    ([1, 2], "expected a mapping"),
    ({"scenario": {"choice": ["paper-5uav-v1", "no-such-scenario"]}}, "each of ["),
    ({"scenario": {"uniform": [0, 1]}}, "expected {choice: [scenario names]}"),
    ({"scenario": {"choice": ["sparse-kill-30uav-v1"]}}, "sets num_neighbours=1"),
    ({"scenario": {"choice": ["hard-3uav-v1"]}, "kill_prob_max": {"uniform": [0.5, 0.8]}},
     "the drawn scenarios set it too"),
])
def test_bad_randomize_entries_are_refused_naming_the_field(randomize, message):
    with pytest.raises(ConfigError) as error:
        _config(randomize)
    assert message in str(error.value)


def test_a_field_both_drawn_and_given_in_env_params_is_refused():
    raw = {**BASE, "env": {"params": {"enemy_speed": 12.0},
                           "randomize": {"enemy_speed": {"uniform": [10.5, 17.5]}}}}
    with pytest.raises(ConfigError, match="env.params.enemy_speed is drawn by env.randomize"):
        config_from_dict(raw)


def test_drawn_scenarios_set_all_their_fields_at_once():
    names = ["paper-5uav-v1", "fast-enemy-5uav-v1", "close-spawn-3uav-v1", "lone-1uav-v1"]
    env = make_env(_config({"scenario": {"choice": names}}).env.randomize)
    values = jax.device_get(jax.vmap(env.draw_values)(jax.random.split(jax.random.key(0), 64)))
    rows = {tuple(np.concatenate([np.ravel(getattr(SCENARIOS[n].make_params(), f))
                                  for f in sorted(values)]).astype(np.float32)) for n in names}
    drawn = {tuple(np.concatenate([np.ravel(values[f][i]) for f in sorted(values)]))
             for i in range(64)}
    assert drawn == rows  # every draw one whole scenario, and every scenario drawn
    assert sorted(values) == ["attack_radius", "enemy_spawn_high", "enemy_spawn_low",
                              "enemy_speed", "kill_prob_max"]
