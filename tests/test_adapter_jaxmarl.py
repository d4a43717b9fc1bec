"""JaxMARL-style adapter: shapes without JaxMARL, agreement with the native env, errors,
and an IPPO-style loop under `jit` with JaxMARL's own LogWrapper around it."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxmarl.wrappers.baselines import LogWrapper

import uavdef_jax
from uavdef_jax.adapters import JaxMARLEnv
from uavdef_jax.env.reward import TIMEOUT

ROOT = Path(__file__).resolve().parents[1]
NUM_UAVS = 3

# Equal up to float rounding: a jitted program may fuse what eager code does not.
close = functools.partial(chex.assert_trees_all_close, rtol=1e-5, atol=1e-5)

SHAPES_WITHOUT_JAXMARL = textwrap.dedent("""
    import json, sys
    for blocked in ("jaxmarl", "gymnax", "pettingzoo"):
        sys.modules[blocked] = None  # any import of it raises ImportError
    import jax
    from uavdef_jax.adapters import JaxMARLEnv

    env = JaxMARLEnv(num_uavs=3)
    keys = jax.random.split(jax.random.key(0), 2)
    obs, state = jax.vmap(env.reset)(keys)
    actions = {agent: jax.numpy.zeros((2, 2)) for agent in env.agents}
    obs, state, rewards, dones, infos = jax.vmap(env.step)(keys, state, actions)
    shape = lambda tree: {k: [list(v.shape), str(v.dtype)] for k, v in tree.items()}
    print(json.dumps({"agents": env.agents, "num_agents": env.num_agents,
                      "obs": shape(obs), "rewards": shape(rewards), "dones": shape(dones),
                      "infos": shape(infos),
                      "observation_space": list(env.observation_space("uav_0").shape),
                      "action_space": list(env.action_space("uav_2").shape)}))
""")


@pytest.fixture(scope="module")
def started():
    """A 3-UAV adapter and the state of one of its episodes."""
    env = JaxMARLEnv(num_uavs=NUM_UAVS)
    return env, env.reset(jax.random.key(0))[1]


def test_shapes_without_jaxmarl_installed():
    result = subprocess.run([sys.executable, "-c", SHAPES_WITHOUT_JAXMARL], cwd=ROOT,
                            capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout.strip().splitlines()[-1])
    agents = ["uav_0", "uav_1", "uav_2"]
    assert got["agents"] == agents and got["num_agents"] == 3
    assert got["obs"] == dict.fromkeys(agents, [[2, 34], "float32"])
    assert got["rewards"] == dict.fromkeys(agents, [[2], "float32"])
    assert got["dones"] == dict.fromkeys([*agents, "__all__"], [[2], "bool"])
    per_agent = {"outcome": "int32", "guidance": "int32", "episode_length": "int32",
                 "episode_index": "int32", "invalid_actions": "int32", "crashed": "bool",
                 "fired": "bool", "kills": "bool", "terminated": "bool", "truncated": "bool"}
    assert got["infos"] == {name: [[2, 3], dtype] for name, dtype in per_agent.items()}
    assert got["observation_space"] == [34] and got["action_space"] == [2]


def test_step_is_the_native_step_split_per_agent():
    adapter = JaxMARLEnv(num_uavs=NUM_UAVS, attack_radius=2.5)
    native, params = uavdef_jax.make(NUM_UAVS, attack_radius=2.5)
    assert adapter.params == params
    obs, state = adapter.reset(jax.random.key(1))
    native_obs, native_state = jax.jit(native.reset)(jax.random.key(1), params)
    close(np.stack([obs[a] for a in adapter.agents]), native_obs)
    action = jnp.array([[2.0, -1.0], [0.5, 0.3], [-2.0, 1.0]])
    actions = dict(zip(adapter.agents, action, strict=True))
    obs, state, rewards, dones, infos = adapter.step(jax.random.key(2), state, actions)
    n_obs, n_state, n_reward, terminated, truncated, n_info = jax.jit(native.step)(
        jax.random.key(2), native_state, action, params)
    close(np.stack([obs[a] for a in adapter.agents]), n_obs)
    close(np.stack([rewards[a] for a in adapter.agents]), n_reward)
    close(state, n_state)
    assert set(dones) == {*adapter.agents, "__all__"}
    assert all(bool(d) == bool(terminated | truncated) for d in dones.values())
    np.testing.assert_array_equal(infos["outcome"], np.full(NUM_UAVS, n_info["outcome"]))
    np.testing.assert_array_equal(infos["fired"], n_info["fired"])
    space = adapter.action_space("uav_1")
    np.testing.assert_array_equal(space.high, [2.0, 1.0])
    assert bool(space.contains(space.sample(jax.random.key(3))))
    assert not bool(space.contains(jnp.array([2.5, 0.0])))
    assert adapter.agent_classes == {"uav": adapter.agents}


def test_reset_state_and_step_env_at_the_end_of_an_episode():
    env = JaxMARLEnv(num_uavs=NUM_UAVS, max_steps=1)  # every step ends the episode (timeout)
    _, state = env.reset(jax.random.key(0))
    _, chosen = env.reset(jax.random.key(5))
    actions = {agent: jnp.zeros(2) for agent in env.agents}
    obs, next_state, _, dones, infos = env.step(jax.random.key(1), state, actions, chosen)
    assert bool(dones["__all__"]) and bool(infos["truncated"][0])
    jax.tree.map(np.testing.assert_array_equal, next_state, chosen)
    close(obs, env.get_obs(chosen))
    obs, finished, rewards, dones, infos = jax.jit(env.step_env)(jax.random.key(1), state,
                                                                 actions)
    assert int(finished.step_count) == 1 and bool(dones["__all__"])
    assert np.all(np.asarray(infos["outcome"]) == TIMEOUT)
    close(obs, env.get_obs(finished))


@pytest.mark.parametrize(("change", "error", "message"), [
    (lambda a: {k: v for k, v in a.items() if k != "uav_1"}, ValueError,
     r"missing agent\(s\) \['uav_1'\]"),
    (lambda a: {**a, "agent_0": jnp.zeros(2)}, ValueError,
     r"unknown agent name\(s\) \['agent_0'\]; the agents are uav_0 \.\.\. uav_2"),
    (lambda a: {**a, "uav_2": jnp.zeros(3)}, ValueError, r"uav_2 has shape \(3,\)"),
    (lambda a: jnp.zeros((NUM_UAVS, 2)), TypeError, "actions must be a dict"),
])
def test_bad_actions_dict_is_an_error_naming_the_problem(change, error, message, started):
    env, state = started
    actions = {agent: jnp.zeros(2) for agent in env.agents}
    with pytest.raises(error, match=message):
        env.step(jax.random.key(1), state, change(actions))


def test_bad_num_uavs_and_unknown_agent_are_errors():
    with pytest.raises(ValueError, match="num_uavs"):
        JaxMARLEnv(num_uavs=0)
    with pytest.raises(ValueError, match="unknown EnvParams field"):
        JaxMARLEnv(num_uavs=3, attack_radiuss=2.0)
    with pytest.raises(ValueError, match="unknown agent 'uav_3'"):
        JaxMARLEnv(num_uavs=3).observation_space("uav_3")


NUM_ENVS, HORIZON, NUM_STEPS = 4, 5, 12
NUM_ACTORS = NUM_ENVS * NUM_UAVS


def batchify(x: dict, agents: list[str]) -> jax.Array:
    """JaxMARL IPPO's layout: the agents' arrays stacked, one row per actor."""
    return jnp.stack([x[a] for a in agents]).reshape((len(agents) * NUM_ENVS, -1))


def unbatchify(x: jax.Array, agents: list[str]) -> dict:
    x = x.reshape((len(agents), NUM_ENVS, -1))
    return {a: x[i] for i, a in enumerate(agents)}


def test_ippo_style_loop_with_jaxmarl_log_wrapper_under_jit():
    """A Gaussian linear actor acts on vmapped envs in a `lax.scan`, as JaxMARL's IPPO does
    (batchify, unbatchify, infos reshaped to one row per actor), and one policy-gradient
    loss is differentiated through the whole rollout. Episodes time out every HORIZON steps
    (nothing else can end one that soon), so the logged returns can be checked."""
    env = LogWrapper(JaxMARLEnv(num_uavs=NUM_UAVS, max_steps=HORIZON))
    obs_size = env.observation_space(env.agents[0]).shape[0]
    action_size = env.action_space(env.agents[0]).shape[0]
    actor = {"w": 0.1 * jax.random.normal(jax.random.key(7), (obs_size, action_size)),
             "log_std": jnp.zeros(action_size)}

    def rollout(actor, key):
        reset_key, key = jax.random.split(key)
        obs, state = jax.vmap(env.reset)(jax.random.split(reset_key, NUM_ENVS))

        def env_step(carry, step_key):
            obs, state = carry
            act_key, env_key = jax.random.split(step_key)
            mean = batchify(obs, env.agents) @ actor["w"]
            noise = jax.random.normal(act_key, mean.shape)
            action = jax.lax.stop_gradient(mean + jnp.exp(actor["log_std"]) * noise)
            log_prob = -0.5 * jnp.sum(((action - mean) / jnp.exp(actor["log_std"])) ** 2
                                      + 2 * actor["log_std"], axis=-1)
            obs, state, reward, done, info = jax.vmap(env.step)(
                jax.random.split(env_key, NUM_ENVS), state, unbatchify(action, env.agents))
            info = jax.tree.map(lambda x: x.reshape((NUM_ACTORS,)), info)
            out = {"log_prob": log_prob, "reward": batchify(reward, env.agents)[:, 0],
                   "done": done["__all__"], "outcome": info["outcome"],
                   "uav_reward": jnp.stack([reward[a] for a in env.agents], axis=-1),
                   "returned": info["returned_episode"].reshape((NUM_ENVS, NUM_UAVS)),
                   "returns": info["returned_episode_returns"].reshape((NUM_ENVS, NUM_UAVS)),
                   "lengths": info["returned_episode_lengths"].reshape((NUM_ENVS, NUM_UAVS))}
            return (obs, state), out

        return jax.lax.scan(env_step, (obs, state), jax.random.split(key, NUM_STEPS))[1]

    def loss(actor, key):
        trajectory = rollout(actor, key)
        advantage = trajectory["reward"] - trajectory["reward"].mean()
        return -jnp.mean(trajectory["log_prob"] * advantage), trajectory

    (_, trajectory), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(
        actor, jax.random.key(0))
    trajectory = jax.tree.map(np.asarray, trajectory)
    ends = (np.arange(NUM_STEPS) + 1) % HORIZON == 0
    np.testing.assert_array_equal(trajectory["done"], np.repeat(ends[:, None], NUM_ENVS, 1))
    assert np.all(trajectory["returned"] == ends[:, None, None])
    assert np.all(trajectory["outcome"][ends] == TIMEOUT)
    for end in np.flatnonzero(ends):
        episode = trajectory["uav_reward"][end - HORIZON + 1:end + 1].sum(axis=0)
        np.testing.assert_allclose(trajectory["returns"][end], episode, rtol=1e-5)
        assert np.all(trajectory["lengths"][end] == HORIZON)
    assert all(np.all(np.isfinite(g)) and np.any(g != 0) for g in jax.tree.leaves(grads))
