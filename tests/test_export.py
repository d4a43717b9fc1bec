"""`python -m uavdef_jax.export` and evaluating its policy dirs without the run."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny_runs import copy_run, shared_run

import uavdef_jax
from uavdef_jax import evaluate, export
from uavdef_jax.config import load_config, save_config
from uavdef_jax.evaluation import export as policy_export
from uavdef_jax.evaluation.policies import (
    UncheckedPolicyWarning,
    config_checksum,
    load_policy,
    load_run_policy,
)
from uavdef_jax.evaluation.run import evaluate_run
from uavdef_jax.training.checkpoint import read_meta, tree_checksums
from uavdef_jax.viz.curves import load_metrics

MAX_BYTES = 600_000  # the policy dir is meant to be committed
PRETRAINED = Path(__file__).parents[1] / "pretrained"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A copy of the finished canonical tiny run (checkpoints 2 and 4, a best policy)."""
    return copy_run(shared_run("single"), tmp_path_factory.mktemp("export") / "run")


@pytest.fixture(scope="module")
def policy_dir(run_dir, tmp_path_factory):
    """The run's best policy, exported."""
    return policy_export.export_policy(run_dir, tmp_path_factory.mktemp("exported") / "tiny-5uav")


def tree_digest(path: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under `path` (to check it stays untouched)."""
    return {str(file.relative_to(path)): hashlib.sha256(file.read_bytes()).hexdigest()
            for file in sorted(path.rglob("*")) if file.is_file()}


def test_the_policy_dir_is_small_and_self_contained(run_dir, policy_dir):
    assert sorted(p.name for p in policy_dir.iterdir()) == ["config.yaml", "metrics.csv",
                                                            "policy"]
    for name in ("config.yaml", "metrics.csv"):
        assert (policy_dir / name).read_bytes() == (run_dir / name).read_bytes()
    assert 0 < sum(f.stat().st_size for f in policy_dir.rglob("*") if f.is_file()) < MAX_BYTES
    assert not list(policy_dir.parent.glob(".*"))  # no temporary dir left behind
    best = load_run_policy(run_dir, "best")
    meta = read_meta(policy_dir / "policy")
    assert meta == {
        "source_run_dir": str(run_dir), "source_checkpoint": str(best.checkpoint),
        "chunks": best.meta["chunks"], "greedy_success_rate": best.meta["greedy_success_rate"],
        "greedy_eval_episodes": 16, "train_num_uavs": 5,
        "checksums": {"policy": tree_checksums(best.actor_params),
                      "config.yaml": config_checksum((run_dir / "config.yaml").read_bytes())}}


def test_the_exported_policy_acts_as_the_runs_best_policy(run_dir, policy_dir):
    best = load_run_policy(run_dir, "best")
    loaded = load_policy(policy_dir)
    assert loaded.config == best.config and loaded.source == policy_dir
    for a, b in zip(jax.tree.leaves(best.actor_params), jax.tree.leaves(loaded.actor_params),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    env, params = uavdef_jax.make(num_uavs=30)
    keys = jax.random.split(jax.random.key(1), 64)
    obs, _ = jax.vmap(env.reset, (0, None))(keys, params)  # [64, 30, 34]
    actions = loaded.agent.act(loaded.actor_params, obs)
    assert actions.shape == (64, 30, 2)
    np.testing.assert_array_equal(actions, best.agent.act(best.actor_params, obs))


def test_a_given_checkpoint_records_the_greedy_success_logged_at_its_chunk(run_dir, tmp_path):
    out = policy_export.export_policy(run_dir, tmp_path / "chunk2", run_dir / "checkpoints" / "2")
    meta = read_meta(out / "policy")
    assert meta["chunks"] == 2
    assert meta["greedy_success_rate"] == load_metrics(run_dir / "metrics.csv")[
        "greedy_success_rate"][1]
    latest = policy_export.export_policy(run_dir, tmp_path / "latest", checkpoint=None)
    assert read_meta(latest / "policy")["source_checkpoint"] == str(run_dir / "checkpoints" / "4")


def test_evaluate_a_policy_dir_without_the_run_writes_to_out(policy_dir, tmp_path, capsys):
    before = tree_digest(policy_dir)
    out = tmp_path / "eval"
    code = evaluate.main(["--checkpoint", str(policy_dir), "--num-uavs", "3", "--episodes", "8",
                          "--baselines", "intercept", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    written = json.loads((out / "eval.json").read_text())
    assert json.loads((out / "eval_3uav.json").read_text()) == written
    assert (written["run_dir"], written["policy_dir"]) == (None, str(policy_dir))
    assert written["checkpoint"] == str(policy_dir / "policy")
    assert (written["num_uavs"], written["train_num_uavs"], written["episodes"]) == (3, 5, 8)
    assert set(written["baselines"]) == {"intercept"} and written["notes"] == []
    for name in ("trajectory_3uav.png", "training_curves.png", "parameter_stats.png"):
        assert (out / "figures" / name).read_bytes()[:4] == b"\x89PNG"
    assert tree_digest(policy_dir) == before


def test_evaluate_a_policy_dir_writes_to_runs_eval_by_default(policy_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = evaluate_run(None, checkpoint=policy_dir, episodes=16, figures=False,
                          baselines=[])  # test_evaluate.py's count: its compiled rollout
    out = Path("runs") / "eval" / policy_dir.name
    assert result["out_dir"] == str(out)
    assert json.loads((out / "eval.json").read_text())["episodes"] == 16
    assert not (policy_dir / "eval.json").exists()


def test_export_refuses_a_non_empty_out_dir_unless_forced(run_dir, tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    argv = ["--run-dir", str(run_dir), "--out", str(out)]
    assert export.main(argv) == 2
    error = capsys.readouterr().err
    assert str(out) in error and "not empty" in error and "--force" in error
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert export.main([*argv, "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "metrics.csv", "policy"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert export.main(["--run-dir", str(run_dir), "--out", str(empty)]) == 0


def test_a_failed_export_leaves_nothing_behind(run_dir, tmp_path, monkeypatch):
    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(policy_export, "save_policy", fail)
    with pytest.raises(OSError, match="disk full"):
        policy_export.export_policy(run_dir, tmp_path / "new")
    assert list(tmp_path.iterdir()) == []


def test_force_never_replaces_a_run_nor_writes_inside_one(run_dir, policy_dir, tmp_path, capsys):
    run = copy_run(run_dir, tmp_path / "run")
    before = tree_digest(run)
    other_run = tmp_path / "other-run"  # what is left of a run: its config and metrics
    other_run.mkdir()
    for name in ("config.yaml", "metrics.csv"):
        shutil.copyfile(run / name, other_run / name)
    holder = tmp_path / "holder"
    shutil.copytree(policy_dir, holder / "kept-policy")
    for out, force, message in [
        (run / "checkpoints", True, "is inside"), (run / "best_policy" / "new", False, "is inside"),
        (run / "exported", False, "is inside"), (other_run, True, "holds a training run"),
        (holder, True, "holds the training run or policy dir"),
    ]:
        argv = ["--run-dir", str(run), "--out", str(out)] + (["--force"] if force else [])
        assert export.main(argv) == 2
        error = capsys.readouterr().err
        assert error.startswith(f"uavdef-export: error: output dir {str(out)!r}"), error
        assert message in error and "choose" in error and error.count("\n") == 1
    assert tree_digest(run) == before  # the checkpoints and the best policy survived
    assert sorted(p.name for p in other_run.iterdir()) == ["config.yaml", "metrics.csv"]
    assert [p.name for p in holder.iterdir()] == ["kept-policy"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["holder", "other-run", "run"]


def test_a_forced_replace_that_fails_midway_leaves_the_old_policy_dir(run_dir, policy_dir,
                                                                      tmp_path, monkeypatch):
    old = Path(shutil.copytree(policy_dir, tmp_path / "policy"))
    before = tree_digest(old)
    real_replace = os.replace

    def fail_moving_in(source, target):
        if Path(target) == old and not Path(source).name.endswith(".replaced"):
            raise OSError("disk full")
        real_replace(source, target)

    with monkeypatch.context() as patch:
        patch.setattr(policy_export.os, "replace", fail_moving_in)
        with pytest.raises(OSError, match="disk full"):
            policy_export.export_policy(run_dir, old, run_dir / "checkpoints" / "2", force=True)
    assert tree_digest(old) == before and [p.name for p in tmp_path.iterdir()] == ["policy"]
    policy_export.export_policy(run_dir, old, run_dir / "checkpoints" / "2", force=True)
    assert read_meta(old / "policy")["chunks"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["policy"]  # the old one is deleted


def _without_config_checksum(policy: Path) -> None:
    """Make `policy` look exported before config checksums (its meta's JSON rewritten)."""
    path = policy / "policy" / "meta" / "metadata"
    meta = json.loads(path.read_text())
    del meta["checksums"]["config.yaml"]
    path.write_text(json.dumps(meta))


def test_a_policy_dir_without_a_config_checksum_loads_with_a_warning(policy_dir, tmp_path,
                                                                     capsys):
    policy = Path(shutil.copytree(policy_dir, tmp_path / "policy"))
    _without_config_checksum(policy)
    with pytest.warns(UncheckedPolicyWarning, match="exported without the checksum of its"):
        load_policy(policy)
    assert evaluate.main(["--checkpoint", str(policy), "--out", str(policy / "eval"),
                          "--no-figures"]) == 2
    warning, error = capsys.readouterr().err.splitlines()
    assert warning.startswith(f"uavdef-evaluate: warning: policy dir {str(policy)!r} was "
                              f"exported without the checksum") and "re-export it" in warning
    assert error.startswith("uavdef-evaluate: error: output dir")


def test_every_committed_policy_dir_loads_checked():
    committed = [path for path in PRETRAINED.iterdir() if path.is_dir()]
    assert committed
    for path in committed:
        with warnings.catch_warnings():
            warnings.simplefilter("error", UncheckedPolicyWarning)
            loaded = load_policy(path)
        assert set(loaded.meta["checksums"]) == {"policy", "config.yaml"}, path


def _without(name: str):
    def damage(run: Path) -> None:
        path = run / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()

    return damage


def _extra_cell(run: Path) -> None:
    with (run / "metrics.csv").open("a") as file:
        file.write(",".join(["1"] * (len(load_metrics(run / "metrics.csv")) + 1)) + "\n")


@pytest.mark.parametrize(("damage", "argv", "message"), [
    (None, ["--run-dir", "{tmp}/absent"], "absent' does not exist"),
    (_without("config.yaml"), [], "config.yaml missing"),
    (_without("metrics.csv"), [], "no usable metrics.csv"),
    (_extra_cell, [], "no usable metrics.csv: metrics file"),
    (_without("best_policy"), [], "holds no best policy"),
    (None, ["--checkpoint", "{tmp}/nowhere"], "nowhere' does not exist"),
    (_without("checkpoints/2/policy"), ["--checkpoint", "{run}/checkpoints/2"],
     "missing item(s) ['policy']"),
    (None, ["--out", "{run}/.."], "holds the run"),
    (None, ["--run-dir", "{policy}"], "already an exported policy dir"),
])
def test_export_reports_bad_input(run_dir, policy_dir, tmp_path, capsys, damage, argv, message):
    run = Path(shutil.copytree(run_dir, tmp_path / "run"))
    if damage is not None:
        damage(run)
    values = {"--run-dir": str(run), "--out": str(tmp_path / "out")}
    extra = [a.format(tmp=tmp_path, run=run, policy=policy_dir) for a in argv]
    for flag, value in zip(extra[::2], extra[1::2], strict=True):
        values[flag] = value
    assert export.main([item for pair in values.items() for item in pair]) == 2
    error = capsys.readouterr().err
    assert message in error and error.startswith("uavdef-export: error: ")
    assert not (tmp_path / "out").exists()


def _remove_actor(policy: Path) -> None:
    shutil.rmtree(policy / "policy" / "policy")


def _garble_actor(policy: Path) -> None:
    (policy / "policy" / "policy" / "_METADATA").write_text("{not json")


def _remove_config(policy: Path) -> None:
    (policy / "config.yaml").unlink()


def _bad_config(policy: Path) -> None:
    (policy / "config.yaml").write_text("agent: {gamma: 7}\n")


def _narrow_config(policy: Path) -> None:
    save_config(load_config(policy / "config.yaml", ["agent.actor_hidden=[8, 8]"]),
                policy / "config.yaml")


def _faster_config(policy: Path) -> None:
    save_config(load_config(policy / "config.yaml", ["env.params.accel_tangential_max=3.0"]),
                policy / "config.yaml")


def _unchecked(*damages):
    """`damages` to a policy dir exported before config checksums."""
    def damage(policy: Path) -> None:
        _without_config_checksum(policy)
        for each in damages:
            each(policy)

    return damage


@pytest.mark.parametrize(("damage", "argv", "message"), [
    (None, [], "no run dir: give --run-dir"),
    (None, ["--checkpoint", "best"], "no run dir"),
    (None, ["--checkpoint", "{tmp}"], "is not a policy dir written by"),
    (None, ["--checkpoint", "{tmp}/absent"], "absent' is not a policy dir"),
    (None, ["--checkpoint", "{run}"], "is a training run, not a policy dir"),
    (None, ["--run-dir", "{policy}"], "is a policy dir written by"),
    (None, ["--run-dir", "{run}", "--checkpoint", "{policy}"], "without --run-dir"),
    (None, ["--checkpoint", "{policy}", "--out", "{policy}/eval"], "inside the policy dir"),
    (_remove_config, ["--checkpoint", "{policy}"], "lacks ['config.yaml']"),
    (_remove_actor, ["--checkpoint", "{policy}"], "missing item(s) ['policy']"),
    (_garble_actor, ["--checkpoint", "{policy}"], "cannot restore 'policy'"),
    (_faster_config, ["--checkpoint", "{policy}"], "does not match the one exported with its "
                                                   "actor (checksum "),
    (_bad_config, ["--checkpoint", "{policy}"], "it was edited after export; re-export the"),
    (_unchecked(_bad_config), ["--checkpoint", "{policy}"], "agent.gamma"),
    (_unchecked(_narrow_config), ["--checkpoint", "{policy}"], "shape"),
])
def test_evaluate_reports_bad_policy_dirs(run_dir, policy_dir, tmp_path, capsys, monkeypatch,
                                          damage, argv, message):
    monkeypatch.chdir(tmp_path)  # where a policy dir's default output would go
    policy = Path(shutil.copytree(policy_dir, tmp_path / "policy"))
    if damage is not None:
        damage(policy)
    extra = [a.format(tmp=tmp_path, run=run_dir, policy=policy) for a in argv]
    assert evaluate.main([*extra, "--episodes", "4", "--no-figures", "--baselines"]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.rglob("eval*.json"))
