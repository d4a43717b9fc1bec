"""Data-parallel training over devices (`train.num_devices`) and over processes.

The test session runs with two XLA CPU devices (conftest.py).
"""

from __future__ import annotations

import copy
import csv
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P

from uavdef_jax import train
from uavdef_jax.agents import make_ddpg
from uavdef_jax.config import AgentConfig, ConfigError, config_from_dict, largest_device_count
from uavdef_jax.devices import DATA_AXIS, device_mesh
from uavdef_jax.replay import Transition
from uavdef_jax.training.metrics import TIMING_COLUMNS
from uavdef_jax.training.program import make_train

ROOT = Path(__file__).resolve().parents[1]
SCALE = (2.0, 1.0)
TINY = {
    "agent": {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "n_step": 3,
              "noise_correlation": 0.9, "noise_sigma_min": 0.1},
    "replay": {"capacity": 4096, "batch_size": 32},
    "train": {"num_envs": 8, "total_env_steps": 8 * 60, "warmup_env_steps": 8 * 10,
              "steps_per_iteration": 2},
}
TINY_CLI = [
    "--config", str(ROOT / "configs" / "paper.yaml"), "--num-envs", "8", "--no-progress",
    "--set", "agent.actor_hidden=[32, 32]", "--set", "agent.critic_hidden=[32, 32]",
    "--set", "replay.capacity=8192", "--set", "replay.batch_size=32",
    "--set", "train.warmup_env_steps=160", "--total-env-steps", "800",
    "--set", "train.num_chunks=4", "--set", "train.checkpoint_every_chunks=2",
    "--devices", "2",
]


def _config(num_devices, **train_overrides):
    raw = copy.deepcopy(TINY)
    raw["train"].update(num_devices=num_devices, **train_overrides)
    return config_from_dict(raw)


def _batch(key, size, obs_dim=34):
    keys = jax.random.split(key, 4)
    return Transition(obs=jax.random.normal(keys[0], (size, obs_dim)),
                      action=jax.random.uniform(keys[1], (size, 2), minval=-1.0, maxval=1.0),
                      reward=jax.random.normal(keys[2], (size,)),
                      next_obs=jax.random.normal(keys[3], (size, obs_dim)),
                      discount=jnp.full((size,), 0.99))


def test_a_data_parallel_update_equals_the_update_on_the_whole_batch():
    """Two devices with half the batch each and averaged gradients take the same step as
    one device with the whole batch (importance weights included)."""
    config = AgentConfig(actor_hidden=(16,), critic_hidden=(16,), twin_critics=True,
                         max_grad_norm=1.0)
    one = make_ddpg(config, SCALE)
    split = make_ddpg(config, SCALE, gradient_axis=DATA_AXIS)
    state = one.init(jax.random.key(0), 34)
    batch, weights = _batch(jax.random.key(1), 64), jax.random.uniform(jax.random.key(2), (64,))

    def update_on_device(state, batch, weights):
        new_state, td, _ = split.update(state, batch, weights)
        return new_state, td

    sharded = jax.jit(jax.shard_map(update_on_device, mesh=device_mesh(2),
                                    in_specs=(P(), P(DATA_AXIS), P(DATA_AXIS)),
                                    out_specs=(P(), P(DATA_AXIS)), check_vma=False))
    expected_state, expected_td, _ = jax.jit(one.update)(state, batch, weights)
    got_state, got_td = sharded(state, batch, weights)
    np.testing.assert_allclose(got_td, expected_td, rtol=1e-5, atol=1e-6)
    for want, got in zip(jax.tree.leaves(expected_state), jax.tree.leaves(got_state),
                         strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_collection_does_not_depend_on_the_device_count():
    """Without learning, one and two devices play the same episodes with the same noise."""
    states, metrics = {}, {}
    for devices in (1, 2):
        states[devices], metrics[devices] = jax.jit(make_train(
            _config(devices, replay_ratio=0.0)))(jax.random.key(3))
    for name in ("episodes", "outcomes", "length_sum", "env_steps"):
        np.testing.assert_array_equal(getattr(metrics[2], name), getattr(metrics[1], name))
    np.testing.assert_allclose(metrics[2].return_sum, metrics[1].return_sum, rtol=1e-5)
    np.testing.assert_allclose(metrics[2].noise_sigma, metrics[1].noise_sigma, rtol=1e-6)
    two, one = states[2], states[1]
    assert two.obs.shape == (2, 4) + one.obs.shape[1:]
    np.testing.assert_allclose(two.obs.reshape(one.obs.shape), one.obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(two.noise.reshape(one.noise.shape), one.noise, atol=1e-6)
    assert int(two.replay.size.sum()) == int(one.replay.size)


@pytest.mark.parametrize("train_overrides, named", [
    ({"num_envs": 6, "total_env_steps": 6 * 60}, "train.num_envs=6"),
    ({"num_devices": 3}, "train.num_envs=8"),
])
def test_shares_that_are_not_whole_are_refused(train_overrides, named):
    raw = copy.deepcopy(TINY)
    raw["train"].update({"num_devices": 4, **train_overrides})
    with pytest.raises(ConfigError, match=rf"train.num_devices=\d is invalid: {named}"):
        config_from_dict(raw)


def test_more_devices_than_jax_sees_is_a_clear_error(tmp_path, capsys):
    assert train.main(TINY_CLI + ["--run-dir", str(tmp_path / "run"), "--devices", "4"]) == 2
    assert f"train.num_devices=4 is invalid: JAX sees {len(jax.devices())}" in \
        capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # checked before anything is written


def test_devices_all_takes_the_most_devices_that_the_sizes_divide():
    eight, six = _config(1), _config(1, num_envs=6, total_env_steps=6 * 60)
    assert largest_device_count([eight], 2) == 2
    assert largest_device_count([eight], 7) == 4  # 8 envs, capacity 4096, batch 32
    assert largest_device_count([eight, six], 8) == 2  # every config of a sweep must fit
    flags = TINY_CLI[:-2] + ["--devices", "all"]
    assert train._devices_override(train.parse_args(flags), []) == [
        f"train.num_devices={min(len(jax.devices()), 8)}"]
    odd = train.parse_args(flags + ["--num-envs", "9"])
    assert train._devices_override(odd, ["train.num_envs=9"]) == ["train.num_devices=1"]


def test_devices_that_are_neither_a_number_nor_all_are_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        train.parse_args(["--devices", "both"])
    assert exit_info.value.code == 2
    assert "'both' is neither a whole number nor 'all'" in capsys.readouterr().err


def _rows(run_dir):
    with (run_dir / "metrics.csv").open(newline="") as file:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                for row in csv.DictReader(file)]


@pytest.fixture(scope="module")
def two_device_seeds(tmp_path_factory):
    """Two seeds of a tiny run vmapped on this process's two devices, to completion."""
    run_dir = tmp_path_factory.mktemp("sharded") / "whole"
    assert train.main(TINY_CLI + ["--run-dir", str(run_dir), "--seeds", "0", "1"]) == 0
    return run_dir


def test_two_devices_with_seeds_train_and_resume_exactly(two_device_seeds, tmp_path):
    """Seeds vmapped inside the sharded program; resuming gives the uninterrupted metrics."""
    whole = {seed: _rows(two_device_seeds / f"seed_{seed}") for seed in (0, 1)}
    assert whole[0] != whole[1]
    assert int(whole[0][-1]["updates"]) > 0
    split = tmp_path / "split"
    shutil.copytree(two_device_seeds, split)
    for seed in (0, 1):  # as if killed after chunk 2's checkpoint
        shutil.rmtree(split / f"seed_{seed}" / "checkpoints" / "4")
    assert train.main(TINY_CLI + ["--run-dir", str(split), "--resume", "--seeds", "0", "1"]) == 0
    assert {seed: _rows(split / f"seed_{seed}") for seed in (0, 1)} == whole


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _train_in_two_processes(run_dir: Path, extra: list[str]) -> None:
    """train.py --distributed as two local processes (one CPU device each, gloo collectives).

    Their output goes to files, not pipes: a process blocked on a full pipe that nobody
    reads yet would stall the other one at their next collective."""
    port = _free_port()
    processes, logs = [], []
    for process_id in (0, 1):
        environment = {**os.environ, "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
                       "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": str(process_id),
                       "JAX_NUM_CPU_DEVICES": "1", "JAX_PLATFORMS": "cpu"}
        logs.append(run_dir.parent / f"process_{process_id}.log")
        with logs[-1].open("w") as log:
            processes.append(subprocess.Popen(
                [sys.executable, str(ROOT / "train.py"), *TINY_CLI, "--distributed",
                 "--run-dir", str(run_dir), *extra],
                env=environment, stdout=log, stderr=subprocess.STDOUT))
    try:
        for process, log in zip(processes, logs, strict=True):
            assert process.wait(timeout=600) == 0, log.read_text()
    finally:  # one that failed leaves the other waiting at a collective
        for process in processes:
            process.kill()


def test_two_processes_resume_checkpoint_and_match_one_process(two_device_seeds, tmp_path):
    """Two processes of one device each resume seed 0 of the one-process two-device run
    from its chunk-2 checkpoint (as if killed there): they train chunks 3 and 4 with the
    one-process episodes and metrics and write a chunk-4 checkpoint holding the
    one-process arrays.

    Up to the last bits: under the suite's fast compile (conftest.py) the program split
    over two processes rounds a few floats apart from the one-process program (after 2
    chunks, metrics mostly within 1e-7 relative, at most 1e-14 absolute on variances near
    1e-11; at most 4e-6 in the replay's stored observations). Under XLA's default compile
    the two match bit for bit, in 2.6 times this test's time (docs/scaling.md)."""
    from uavdef_jax.config import load_config
    from uavdef_jax.training import checkpoint as ckpt
    from uavdef_jax.training.runner import initial_state, make_trainer

    one_process = two_device_seeds / "seed_0"
    run_dir = Path(shutil.copytree(one_process, tmp_path / "distributed"))
    shutil.rmtree(run_dir / "checkpoints" / "4")
    _train_in_two_processes(run_dir, ["--resume"])
    _assert_rows_close(_rows(run_dir), _rows(one_process))
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["2", "4"]
    template = initial_state(make_trainer(load_config(run_dir / "config.yaml")), 0)
    written, expected = (
        ckpt.restore_state(directory / "checkpoints" / "4", template)
        for directory in (run_dir, one_process))
    leaves = [jax.tree.leaves(state.replace(key=jax.random.key_data(state.key)))
              for state in (written, expected)]
    for got, want in zip(*leaves, strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)


def _assert_rows_close(got: list[dict], want: list[dict]) -> None:
    """The same metrics rows: counts and outcomes equal, float metrics within rounding."""
    assert [row.keys() for row in got] == [row.keys() for row in want]
    for got_row, want_row in zip(got, want, strict=True):
        for name, value in got_row.items():
            if value != want_row[name]:
                assert np.isclose(float(value), float(want_row[name]), rtol=1e-5, atol=1e-8), (
                    got_row["chunk"], name, value, want_row[name])


def test_distributed_needs_the_whole_launch_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "127.0.0.1:1")
    monkeypatch.delenv("JAX_NUM_PROCESSES", raising=False)
    monkeypatch.delenv("JAX_PROCESS_ID", raising=False)
    assert train.main(TINY_CLI + ["--run-dir", str(tmp_path / "run"), "--distributed"]) == 2
    assert "['JAX_NUM_PROCESSES', 'JAX_PROCESS_ID'] are not" in capsys.readouterr().err


def test_episodes_split_over_devices_have_the_outcomes_of_one_device():
    from uavdef_jax.baselines import get_policy
    from uavdef_jax.env.environment import UAVDefenseEnv
    from uavdef_jax.evaluation import run_episodes

    params = _config(1).env.make_params()
    env, policy, key = UAVDefenseEnv(), get_policy("intercept"), jax.random.key(5)
    one, two = (run_episodes(env, policy, params, key, 16, num_devices=d) for d in (1, 2))
    for name in one._fields:
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name))
