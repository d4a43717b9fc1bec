"""Sweeps: variants x seeds in as few programs as possible, equal to the runs one by one."""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import itertools
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

import train
from uavdef_jax.config import LearningBudgetWarning, load_config
from uavdef_jax.experiments.sweep import (
    GROUP_LINE,
    SUMMARY_LINE,
    SweepError,
    group_members,
    load_sweep,
    train_sweep,
)
from uavdef_jax.rundir import RunDirError
from uavdef_jax.training.runner import run_training

BASE = {
    "agent": {"actor_hidden": [16], "critic_hidden": [16], "n_step": 2},
    "replay": {"kind": "prioritised", "capacity": 2048, "batch_size": 32, "staging": True},
    "train": {"num_envs": 8, "total_env_steps": 480, "warmup_env_steps": 80,
              "replay_ratio": 1.6, "num_chunks": 2, "greedy_eval_episodes": 16},
}
TIMING_COLUMNS = {"wall_time_s", "env_steps_per_s", "updates_per_s"}


def _write_sweep(tmp_path: Path, **spec) -> Path:
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE))
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({"base": "base.yaml", **spec}))
    return path


def _metrics(path: Path) -> list[dict[str, float]]:
    with open(path) as handle:
        return [{k: float(v) for k, v in row.items() if k not in TIMING_COLUMNS}
                for row in csv.DictReader(handle)]


VARIANTS = [f"actor_lr={lr}_checkpoint_every_chunks={every}"
            for lr in ("0.0001", "0.001") for every in (1, 2)]
SUMMARY_FILES = ("summary.csv", "summary.json")


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory):
    """A 4 x 2 sweep trained by `train.py --sweep`: (sweep file, sweep dir, stdout).

    Two learning rates (traced) times two checkpoint intervals (which take no part in
    the compiled program but split the members into two groups of 4), so that both
    groups run one compiled program.
    """
    tmp_path = tmp_path_factory.mktemp("sweep")
    path = _write_sweep(tmp_path, seeds=[0, 1], eval_episodes=16, grid={
        "agent.actor_lr": [1e-4, 1e-3], "train.checkpoint_every_chunks": [1, 2]})
    stdout = io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(stdout):
        warnings.simplefilter("ignore", LearningBudgetWarning)
        assert train.main(["--sweep", str(path), "--run-dir", str(tmp_path / "sweep"),
                           "--no-progress"]) == 0
    return path, tmp_path / "sweep", stdout.getvalue()


@pytest.mark.filterwarnings("ignore::uavdef_jax.config.LearningBudgetWarning")
def test_a_sweep_equals_its_runs_one_by_one(finished_sweep, tmp_path):
    path, out, printed = finished_sweep
    sweep = load_sweep(path)
    groups = group_members(sweep.members(out))
    assert [len(group) for group in groups] == [4, 4]
    # The lines that benchmarks.ablations reads: two groups of 4 members, the summary's time.
    assert [(g, m) for g, m, _ in GROUP_LINE.findall(printed)] == [("0", "4"), ("1", "4")]
    assert SUMMARY_LINE.search(printed)
    # Two of group 0's four members, which differ in both the learning rate and the seed.
    first, last = groups[0][0], groups[0][-1]
    assert first.config.agent.actor_lr != last.config.agent.actor_lr
    assert first.config.train.seed != last.config.train.seed
    for member in (first, last):
        alone = tmp_path / "alone" / member.run_dir.parent.name / member.run_dir.name
        run_training(member.config, alone, progress=False)
        swept, single = _metrics(member.run_dir / "metrics.csv"), _metrics(alone / "metrics.csv")
        assert len(swept) == len(single) == 2
        for a, b in zip(swept, single, strict=True):
            for name in b:
                np.testing.assert_allclose(a[name], b[name], rtol=1e-4, atol=1e-6,
                                           err_msg=f"{member.run_dir} {name}")
    with open(out / "summary.csv") as handle:
        table = list(csv.DictReader(handle))
    assert [row["rank"] for row in table] == ["1", "2", "3", "4"]
    assert all(float(a["mean_success"]) >= float(b["mean_success"])
               for a, b in itertools.pairwise(table))
    assert sorted(row["variant"] for row in table) == VARIANTS
    assert table[0]["agent.actor_lr"] in ("0.0001", "0.001")
    summary = json.loads((out / "summary.json").read_text())
    intercept = summary["intercept"]  # the heuristic on the same 16 episodes as the variants
    assert intercept["episodes"] == 16 and intercept["success_rate"] > 0.8
    assert intercept["outcomes"]["enemy_destroyed"] == round(16 * intercept["success_rate"])
    assert (out / "summary.png").stat().st_size > 0
    assert train_sweep(sweep, out, resume=True, progress=False) == []
    with pytest.raises(RunDirError, match="--resume"):
        train_sweep(sweep, out, progress=False)
    with pytest.raises(RunDirError, match="differs"):
        train_sweep(load_sweep(path, seeds=[0]), out, resume=True)
    assert not (out / ".lock").exists()


@pytest.mark.parametrize("killed", ["during group 0", "between the groups"])
def test_a_sweep_killed_midway_resumes_to_the_uninterrupted_summary(
        finished_sweep, tmp_path, capsys, killed):
    """The sweep dir as a kill leaves it: during group 0 (its members' latest checkpoint,
    of chunk 2, unwritten: they resume from checkpoint 1), or after group 0 (nothing of
    group 1 written); neither has written the summary. `train.py --sweep --resume`
    trains what is missing and ends with the summary of the uninterrupted sweep."""
    path, whole, _ = finished_sweep
    out = shutil.copytree(whole, tmp_path / "sweep")
    groups = group_members(load_sweep(path).members(out))
    for name in (*SUMMARY_FILES, "summary.png"):
        (out / name).unlink()
    for variant in {member.run_dir.parent for member in groups[1]}:
        shutil.rmtree(variant)
    if killed == "during group 0":
        for member in groups[0]:
            shutil.rmtree(member.run_dir / "checkpoints" / "2")
    assert train.main(["--sweep", str(path), "--run-dir", str(out), "--no-progress",
                       "--resume"]) == 0
    trained = [g for g, _, _ in GROUP_LINE.findall(capsys.readouterr().out)]
    assert trained == (["0", "1"] if killed == "during group 0" else ["1"])
    for name in SUMMARY_FILES:
        assert (out / name).read_text() == (whole / name).read_text(), name
    for member in groups[0] + groups[1]:
        relative = member.run_dir.relative_to(out)
        assert _learning_text(member.run_dir) == _learning_text(whole / relative), relative


def _learning_text(run_dir: Path) -> list[dict[str, str]]:
    """metrics.csv's rows as written, without the columns that time the machine."""
    with open(run_dir / "metrics.csv") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                for row in csv.DictReader(handle)]


def test_a_locked_or_unwritable_sweep_dir_is_refused_naming_the_cause(
        tmp_path, capsys, monkeypatch):
    from uavdef_jax.evaluation import report
    from uavdef_jax.rundir import lock_run_dir

    path = _write_sweep(tmp_path, grid={"agent.gamma": [0.9]})
    out = tmp_path / "out"
    argv = ["--sweep", str(path), "--run-dir", str(out), "--no-progress"]
    with lock_run_dir(out):
        assert train.main(argv) == 2
    assert f"run dir '{out}' is in use by process {os.getpid()}" in capsys.readouterr().err

    def disk_full(*args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(report, "write_json_atomically", disk_full)
    assert train.main(argv) == 2
    assert (f"train.py: error: cannot write '{out / 'sweep.json'}': No space left on device"
            in capsys.readouterr().err)
    assert not out.exists()


def test_fields_that_shape_the_program_split_the_sweep_into_groups(tmp_path):
    path = _write_sweep(tmp_path, seeds=[0, 1], grid={
        "agent.gamma": [0.9, 0.99], "agent.critic_layer_norm": [True, False]})
    groups = group_members(load_sweep(path).members(tmp_path / "out"))
    assert [len(group) for group in groups] == [4, 4]
    for group in groups:
        assert len({m.config.agent.critic_layer_norm for m in group}) == 1
        assert {m.config.agent.gamma for m in group} == {0.9, 0.99}


def test_random_samples_are_reproducible_and_inside_their_ranges(tmp_path):
    space = {"agent.actor_lr": {"log_uniform": [1e-5, 1e-3]},
             "agent.gamma": {"uniform": [0.95, 0.99]}, "agent.n_step": {"choice": [1, 3]}}
    path = _write_sweep(tmp_path, random={"samples": 6, "seed": 3, "space": space})
    first, again = load_sweep(path), load_sweep(path)
    assert [v.config for v in first.variants] == [v.config for v in again.variants]
    assert [v.name for v in first.variants][:2] == ["sample_0", "sample_1"]
    for variant in first.variants:
        agent = variant.config.agent
        assert 1e-5 <= agent.actor_lr <= 1e-3 and 0.95 <= agent.gamma <= 0.99
        assert agent.n_step in (1, 3)
    assert first.varied == ("agent.actor_lr", "agent.gamma", "agent.n_step")


def test_explicit_variants_apply_their_overrides(tmp_path):
    path = _write_sweep(tmp_path, variants={"base": [], "tanh": ["agent.critic_output=tanh"]},
                        set=["agent.gamma=0.95", "agent.critic_output=linear"])
    sweep = load_sweep(path, overrides=["train.num_envs=4"], seeds=[2])
    outputs = {v.name: v.config.agent.critic_output for v in sweep.variants}
    assert outputs == {"base": "linear", "tanh": "tanh"}
    assert all(v.config.agent.gamma == 0.95 and v.config.train.num_envs == 4
               for v in sweep.variants)
    assert sweep.seeds == (2,)
    assert sweep.members(tmp_path)[0].run_dir == tmp_path / "base" / "seed_2"


@pytest.mark.parametrize(("spec", "named"), [
    ({"grid": {"agent.gamma": [0.9]}, "colour": 1}, "colour"),
    ({"grid": {"agent.gamma": [0.9]}, "variants": {"a": []}}, "exactly one"),
    ({}, "exactly one"),
    ({"grid": {"agent.gamma": 0.9}}, "grid.agent.gamma"),
    ({"grid": {"agent.gamma": [1.5]}}, "agent.gamma"),
    ({"grid": {"agent.no_such_key": [1]}}, "agent.no_such_key"),
    ({"random": {"samples": 0, "space": {"agent.gamma": {"uniform": [0.9, 0.99]}}}},
     "random.samples"),
    ({"random": {"samples": 2, "space": {"agent.gamma": {"normal": [0.9, 0.99]}}}},
     "random.space.agent.gamma"),
    ({"random": {"samples": 2, "space": {"agent.actor_lr": {"log_uniform": [0, 1]}}}},
     "log_uniform"),
    ({"variants": {"a/b": []}}, "variant name"),
    ({"variants": {"a": "agent.gamma=0.9"}}, "variants.a"),
    ({"grid": {"agent.gamma": [0.9]}, "seeds": [0, 0]}, "seeds"),
    ({"grid": {"agent.gamma": [0.9]}, "eval_episodes": 0}, "eval_episodes"),
    ({"grid": {"agent.gamma": [0.9]}, "set": "agent.gamma=0.9"}, "set"),
])
def test_bad_sweep_files_are_rejected_naming_the_key(tmp_path, spec, named):
    with pytest.raises(SweepError, match=named):
        load_sweep(_write_sweep(tmp_path, **spec))


def test_a_missing_sweep_file_or_base_is_named(tmp_path):
    with pytest.raises(SweepError, match="cannot read sweep"):
        load_sweep(tmp_path / "nope.yaml")
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"base": "missing.yaml", "grid": {"agent.gamma": [0.9]}}))
    with pytest.raises(SweepError, match="missing.yaml"):
        load_sweep(path)


def test_cli_refuses_a_config_or_seed_with_a_sweep(tmp_path, capsys):
    path = _write_sweep(tmp_path, grid={"agent.gamma": [0.9]})
    assert train.main(["--sweep", str(path), "--config", "configs/default.yaml"]) == 2
    assert "--sweep" in capsys.readouterr().err
    assert train.main(["--sweep", str(tmp_path / "none.yaml")]) == 2
    assert "cannot read sweep" in capsys.readouterr().err


@pytest.mark.parametrize("path", sorted(Path("configs/sweeps").glob("*.yaml")), ids=str)
def test_the_shipped_sweeps_load(path):
    sweep = load_sweep(path)
    base = load_config("configs/default.yaml")
    assert sweep.variants and len(group_members(sweep.members(Path("out")))) >= 1
    assert all(v.config.train.num_envs == base.train.num_envs for v in sweep.variants)


@pytest.mark.filterwarnings("ignore::uavdef_jax.config.LearningBudgetWarning")
def test_every_traceable_field_can_vary_inside_one_program():
    import jax

    from uavdef_jax.config import config_from_dict
    from uavdef_jax.training.program import make_trainer
    from uavdef_jax.training.traced import TRACEABLE_FIELDS, stacked_values, with_values

    raw = {**BASE, "agent": {**BASE["agent"], "critic_bins": 5, "critic_output": "linear",
                             "twin_critics": True, "policy_delay": 2, "max_grad_norm": 1.0,
                             "target_noise_sigma": 0.2, "actor_preactivation_penalty": 0.01,
                             "policy_average": 0.9, "noise_correlation": 0.9,
                             "lr_final_fraction": 0.1}}
    other = {"agent": {"actor_lr": 1e-3, "critic_lr": 1e-2, "gamma": 0.9,
                       "target_sliding_factor": 0.5, "target_update_period": 3,
                       "noise_sigma_min": 0.1, "noise_sigma_max": 0.3,
                       "noise_final_fraction": 0.5, "noise_correlation": 0.0,
                       "critic_v_min": -3.0, "critic_v_max": 3.0, "reward_scale": 0.1,
                       "max_grad_norm": 0.0, "lr_final_fraction": 1.0,
                       "target_noise_sigma": 0.0, "target_noise_clip": 0.3,
                       "actor_preactivation_penalty": 0.0, "policy_average": 0.0,
                       # PPO's (a DDPG program reads none of them; tests/test_ppo.py traces them)
                       "gae_lambda": 0.9, "clip_range": 0.1, "entropy_coef": 0.01,
                       "value_coef": 1.0, "log_std_init": -1.0},
             "replay": {"alpha": 0.3, "mu": 2.0, "b": 0.1, "beta_start": 0.2, "beta_end": 0.8,
                        "priority_eps": 0.01}}
    configs = [config_from_dict(raw), config_from_dict(
        {name: {**raw.get(name, {}), **other.get(name, {})} for name in {*raw, *other}})]
    names = TRACEABLE_FIELDS
    assert all(len({str(c) for c in stacked_values(configs, (name,)).values[name]}) == 2
               for name in names)
    trainer = make_trainer(configs[0])
    states = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.key(0), 2))
    first = configs[0].warmup_iterations

    def run(values, state):
        member = make_trainer(with_values(configs[0], values))
        return member.run_iterations(state, 4, first)

    states, metrics = jax.jit(jax.vmap(run))(stacked_values(configs, names), states)
    assert np.all(np.asarray(metrics.updates) > 0)
    assert np.all(np.isfinite(np.asarray(metrics.critic_loss_sum)))
    assert not np.allclose(np.asarray(metrics.noise_sigma[0]), np.asarray(metrics.noise_sigma[1]))


@pytest.mark.parametrize(("spec", "message"), [
    ({"grid": {f"agent.{name}": [0.1, 0.2, 0.3, 0.4] for name in (
        "actor_lr", "critic_lr", "gamma", "target_sliding_factor", "noise_sigma_min",
        "noise_sigma_max", "noise_final_fraction", "noise_correlation", "reward_scale",
        "max_grad_norm", "lr_final_fraction", "target_noise_sigma")}},
     "grid (4 x 4 x 4 x 4 x 4 x 4 x 4 x 4 x 4 x 4 x 4 x 4 values) makes 16777216 variants x 1 "
     "seed(s) = 16777216 members, more than the 4096 a sweep may train"),
    ({"grid": {"agent.gamma": [i / 100 for i in range(64)]}, "seeds": list(range(65))},
     "grid (64 values) makes 64 variants x 65 seed(s) = 4160 members"),
    ({"random": {"samples": 10**9, "space": {"agent.gamma": {"uniform": [0.9, 0.99]}}}},
     "random.samples=1000000000 makes 1000000000 variants x 1 seed(s)"),
    *[({"random": {"samples": 2, "space": {"agent.gamma": {"uniform": bounds}}}},
       f"random.space.agent.gamma.uniform={bounds!r} is invalid: expected [low, high], finite "
       f"numbers with low < high") for bounds in ([0.9, float("inf")], [float("nan"), 1.0],
                                                  [0.5, 0.5], [0.99, 0.9], [True, 1.0])],
    ({"random": {"samples": 2, "seed": None, "space": {"agent.gamma": {"choice": [0.9]}}}},
     "random.seed=None is invalid: expected an integer in [0, 2**32)"),
    *[({"grid": {"agent.gamma": [0.9]}, "seeds": seeds}, f"seeds={seeds!r} is invalid: give "
       f"distinct seeds, each an integer in [0, 2**32)") for seeds in ([], None, [2**32], [-1])],
    ({"grid": {"agent.gamma": [0.9]}, "eval_episodes": 2**24 + 1},
     "eval_episodes=16777217 is invalid: expected an integer in [1, 16777216]"),
    ({"grid": {7: [0.9]}}, "grid key 7 is invalid: expected a dotted config field"),
])
def test_sweeps_too_large_or_with_bad_seeds_or_bounds_are_refused(tmp_path, spec, message):
    with pytest.raises(SweepError) as error:
        load_sweep(_write_sweep(tmp_path, **spec))
    assert str(error.value).startswith(message)


def test_seeds_given_with_a_sweep_are_checked_as_the_file_s(tmp_path, capsys):
    path = _write_sweep(tmp_path, grid={"agent.gamma": [0.9]})
    for seeds in ([0, 0], [-1], [2**32]):
        with pytest.raises(SweepError, match=r"give distinct seeds, each an integer in"):
            load_sweep(path, seeds=seeds)
    assert train.main(["--sweep", str(path), "--run-dir", str(tmp_path / "out"),
                       "--seeds", "1", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("train.py: error: seeds=[1, 1] is invalid: give distinct seeds")
    assert err.count("\n") == 1 and not (tmp_path / "out").exists()


@pytest.mark.parametrize(("base", "message"), [
    ("agent: [unclosed\n", "is not valid YAML: "),
    ("- 1\n- 2\n", "must be a mapping of sections, got [1, 2]"),
    ("train: {seed: " + "9" * 5000 + "}\n", "holds a value that PyYAML cannot convert"),
])
def test_a_malformed_base_config_is_named(tmp_path, base, message):
    path = _write_sweep(tmp_path, grid={"agent.gamma": [0.9]})
    (tmp_path / "base.yaml").write_text(base)
    with pytest.raises(SweepError) as error:
        load_sweep(path)
    assert str(error.value).startswith("base='base.yaml': ")
    assert str(tmp_path / "base.yaml") in str(error.value) and message in str(error.value)
