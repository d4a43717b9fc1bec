"""`python -m uavdef_jax.evaluate` on one tiny real training run, and `uavdef_jax.viz.curves`."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.figure import Figure
from tiny_runs import copy_run as shared_copy
from tiny_runs import shared_run

import uavdef_jax
from uavdef_jax import evaluate
from uavdef_jax.agents import make_ddpg
from uavdef_jax.config import load_config, save_config
from uavdef_jax.evaluation import evaluation_keys, run_episodes
from uavdef_jax.evaluation import run as evaluation
from uavdef_jax.evaluation.policies import GreedyPolicy
from uavdef_jax.training.checkpoint import CheckpointError
from uavdef_jax.viz import curves

PAPER = Path(__file__).parents[1] / "configs" / "paper.yaml"
# The suite's episode count at 5 UAVs: the notebook, the rollout command and the other
# evaluations of the canonical run reuse these compiled rollouts.
EPISODES = 16
BASELINES = {"random", "pursuit", "intercept"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A copy of the finished canonical tiny run (checkpoints 2 and 4), 5 UAVs."""
    return shared_copy(shared_run("single"), tmp_path_factory.mktemp("evaluate") / "run")


@pytest.fixture(scope="module")
def result(run_dir):
    return evaluation.evaluate_run(run_dir, episodes=EPISODES, seed=3)


def copy_run(run_dir: Path, tmp_path: Path, with_eval: bool = False) -> Path:
    """A copy of the run, as training left it unless `with_eval` (then with eval outputs)."""
    ignore = None if with_eval else shutil.ignore_patterns("eval*.json", "figures")
    return Path(shutil.copytree(run_dir, tmp_path / "copy", ignore=ignore))


def check_summary(summary: dict, episodes: int) -> None:
    assert summary["episodes"] == episodes
    rate, (low, high) = summary["success_rate"], summary["success_ci95"]
    assert 0.0 <= low <= rate <= high <= 1.0
    assert sum(summary["outcomes"].values()) == episodes
    assert summary["outcomes"]["enemy_destroyed"] == round(rate * episodes)
    assert 0 < summary["mean_episode_length"] <= 400
    per_law = summary["per_guidance"].values()
    assert sum(s["episodes"] for s in per_law) == episodes
    for law in per_law:
        assert sum(law["outcomes"].values()) == law["episodes"]


def test_eval_json_holds_learned_and_baselines_on_the_same_episodes(result, run_dir):
    written = json.loads((run_dir / "eval.json").read_text())
    assert written == json.loads(json.dumps(result))
    assert json.loads((run_dir / "eval_5uav.json").read_text()) == written
    assert written["num_uavs"] == written["train_num_uavs"] == 5
    assert (written["episodes"], written["seed"]) == (EPISODES, 3)
    assert written["checkpoint"] == str(run_dir / "checkpoints" / "4")
    assert written["checkpoint_chunks"] == 4
    check_summary(written["learned"], EPISODES)
    assert set(written["baselines"]) == set(written["comparison"]) == BASELINES
    laws = {name: s["episodes"] for name, s in written["learned"]["per_guidance"].items()}
    for name, summary in written["baselines"].items():
        check_summary(summary, EPISODES)
        # The same reset keys: every policy meets the same guidance law in each episode.
        assert {law: s["episodes"] for law, s in summary["per_guidance"].items()} == laws
        assert written["comparison"][name] in evaluation.VERDICTS
    assert written["baselines"]["intercept"]["success_rate"] > 0.8
    assert written["notes"] == []


def test_figures_are_written(result, run_dir):
    names = ["trajectory_5uav.png", "training_curves.png", "parameter_stats.png"]
    for name in names:
        path = run_dir / "figures" / name
        assert str(path) in result["files"]
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_cli_evaluates_another_swarm_size_from_a_given_checkpoint(result, run_dir, tmp_path,
                                                                  capsys):
    run = copy_run(run_dir, tmp_path, with_eval=True)
    checkpoint = run / "checkpoints" / "2"
    code = evaluate.main(["--run-dir", str(run), "--num-uavs", "2", "--episodes", "16",
                          "--checkpoint", str(checkpoint), "--no-figures", "--baselines"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "evaluated with 2 UAVs" in printed and "95% CI" in printed and "no baselines" in printed
    written = json.loads((run / "eval_2uav.json").read_text())
    assert json.loads((run / "eval.json").read_text()) == written
    assert (written["num_uavs"], written["train_num_uavs"], written["episodes"]) == (2, 5, 16)
    assert written["checkpoint"] == str(checkpoint) and written["checkpoint_chunks"] == 2
    assert written["baselines"] == written["comparison"] == {}
    check_summary(written["learned"], 16)
    assert json.loads((run / "eval_5uav.json").read_text())["num_uavs"] == 5
    assert not (run / "figures" / "trajectory_2uav.png").exists()


def test_cli_evaluates_the_best_policy(run_dir, tmp_path, capsys):
    run = copy_run(run_dir, tmp_path)
    code = evaluate.main(["--run-dir", str(run), "--episodes", str(EPISODES),
                          "--checkpoint", "best", "--no-figures", "--baselines"])
    assert code == 0, capsys.readouterr().err
    written = json.loads((run / "eval.json").read_text())
    assert "best_policy" in written["checkpoint"]
    check_summary(written["learned"], EPISODES)


def _remove_best_policy(run: Path) -> None:
    shutil.rmtree(run / "best_policy")


def _remove_checkpoints(run: Path) -> None:
    shutil.rmtree(run / "checkpoints")


def _remove_policy_item(run: Path) -> None:
    shutil.rmtree(run / "checkpoints" / "4" / "policy")


def _remove_config(run: Path) -> None:
    (run / "config.yaml").unlink()


def _narrow_actor(run: Path) -> None:
    save_config(load_config(run / "config.yaml", ["agent.actor_hidden=[8, 8]"]),
                run / "config.yaml")


@pytest.mark.parametrize(("damage", "extra", "message"), [
    (_remove_config, [], "config.yaml missing"),
    (_remove_checkpoints, [], "no complete checkpoint"),
    (_remove_policy_item, [], "missing item(s) ['policy']"),
    (_narrow_actor, [], "where this config needs (8,) (at params/Dense_0/bias)"),
    (None, ["--checkpoint", "nowhere"], "'nowhere' does not exist"),
    (_remove_best_policy, ["--checkpoint", "best"], "holds no best policy"),
    (None, ["--num-uavs", "65"], "num_uavs=65"),
])
def test_cli_reports_bad_runs_and_checkpoints(run_dir, tmp_path, capsys, damage, extra,
                                              message):
    run = copy_run(run_dir, tmp_path)
    if damage is not None:
        damage(run)
    assert evaluate.main(["--run-dir", str(run), "--episodes", "4", *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (run / "eval.json").exists()


def test_cli_never_writes_into_the_runs_own_files(run_dir, tmp_path, capsys):
    """Refused after the policy is loaded, before a rollout is compiled."""
    run = copy_run(run_dir, tmp_path)
    before = {path: path.read_bytes() for path in run.rglob("*") if path.is_file()}
    for out, message in [
        ("metrics.csv", "is a file; evaluate writes its files into a dir"),
        ("config.yaml", "is a file"), ("checkpoints", "which only training writes"),
        ("checkpoints/4/eval", "which only training writes"),
        ("best_policy/x.json", "which only training writes"),
    ]:
        assert evaluate.main(["--run-dir", str(run), "--episodes", "4", "--no-figures",
                              "--baselines", "--out", str(run / out)]) == 2
        error = capsys.readouterr().err
        assert error.startswith(f"uavdef-evaluate: error: output dir {str(run / out)!r}")
        assert message in error
    assert {path: path.read_bytes() for path in run.rglob("*") if path.is_file()} == before


def test_cli_reports_a_missing_run_dir(tmp_path, capsys):
    assert evaluate.main(["--run-dir", str(tmp_path / "absent")]) == 2
    assert "absent" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "flag"), [(["--episodes", "0"], "--episodes"),
                                            (["--num-uavs", "0"], "--num-uavs"),
                                            (["--baselines", "nope"], "--baselines")])
def test_cli_rejects_bad_arguments(tmp_path, capsys, argv, flag):
    with pytest.raises(SystemExit) as exit_info:
        evaluate.main(["--run-dir", str(tmp_path), *argv])
    assert exit_info.value.code == 2
    assert flag in capsys.readouterr().err


def test_library_rejects_bad_values(run_dir):
    with pytest.raises(ValueError, match="episodes=0"):
        evaluation.evaluate_run(run_dir, episodes=0)
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        evaluation.evaluate_run(run_dir, baselines=["nope"])
    with pytest.raises(CheckpointError, match="does not exist"):
        evaluation.evaluate_run(run_dir, checkpoint=run_dir / "checkpoints" / "7")


def test_comparison_verdicts_and_wording():
    def summary(rate, low, high):
        return {"success_rate": rate, "success_ci95": [low, high]}

    learned, weak, strong = summary(0.9, 0.85, 0.94), summary(0.5, 0.4, 0.6), summary(
        0.99, 0.96, 1.0)
    assert evaluation.compare(learned, weak) == "better"
    assert evaluation.compare(learned, strong) == "worse"
    assert evaluation.compare(learned, summary(0.92, 0.9, 0.95)) == "overlapping"
    result = {"learned": learned, "episodes": 100,
              "baselines": {"random": weak, "intercept": strong},
              "comparison": {"random": "better", "intercept": "worse"}}
    head, verdicts = evaluation.format_comparison(result).splitlines()
    assert head == "learned 90.0% [85.0, 94.0] vs intercept 99.0%, random 50.0%"
    assert verdicts.startswith("the learned policy is worse than intercept; beats random (")
    result["comparison"]["random"] = "worse"
    verdicts = evaluation.format_comparison(result).splitlines()[1]
    assert verdicts.startswith("the learned policy is worse than intercept and random (")


def write_synthetic_metrics(path: Path) -> None:
    """Three chunks; no episode ended in the first; layers Dense_0, Dense_2, Dense_10."""
    layers = ("Dense_10", "Dense_0", "Dense_2")
    params = [f"params/{net}/{layer}/{kind}/{stat}"
              for net in ("actor", "critic", "target_actor", "target_critic")
              for layer in layers for kind in ("bias", "kernel") for stat in ("mean", "var")]
    columns = ["env_steps", "episodes", "wall_time_s", "return_mean", "success_rate", *params]
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        for chunk in range(3):
            values = [400 * (chunk + 1), 10 * chunk, 1.5 * (chunk + 1),
                      "" if chunk == 0 else 20.0 * chunk, "" if chunk == 0 else 0.25 * chunk]
            writer.writerow(values + [0.01 * chunk + i * 1e-4 for i in range(len(params))])


def test_curves_from_a_synthetic_metrics_file(tmp_path):
    path = tmp_path / "metrics.csv"
    write_synthetic_metrics(path)
    metrics = curves.load_metrics(path)
    assert metrics["env_steps"].tolist() == [400.0, 800.0, 1200.0]
    assert math.isnan(metrics["success_rate"][0]) and metrics["success_rate"][2] == 0.5

    index = curves.parameter_columns(metrics)
    assert list(index) == ["actor", "critic"]
    assert list(index["actor"]) == ["Dense_0", "Dense_2", "Dense_10"]
    assert index["critic"]["Dense_2"][("target", "kernel", "var")] == (
        "params/target_critic/Dense_2/kernel/var")
    assert len(index["actor"]["Dense_0"]) == 8

    fig = curves.plot_training_curves(metrics)
    assert isinstance(fig, Figure) and len(fig.axes) == 4
    assert {ax.get_xlabel() for ax in fig.axes} == {"episodes", "wall-clock training time (s)"}
    line = fig.axes[1].get_lines()[0]
    assert np.allclose(line.get_xdata(), [0, 10, 20], equal_nan=True)

    fig = curves.plot_parameter_stats(metrics)
    visible = [ax for ax in fig.axes if ax.axison]
    assert len(visible) == 3 * 4  # 3 layers x (actor, critic) x (mean, var)
    assert visible[0].get_title() == "actor Dense_0 mean" and len(visible[0].get_lines()) == 4
    saved = curves.save_figure(fig, tmp_path / "new" / "stats.png")
    assert saved.read_bytes()[:4] == b"\x89PNG"


def test_curves_report_unusable_metrics(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        curves.load_metrics(tmp_path / "absent.csv")
    (tmp_path / "empty.csv").write_text("episodes,success_rate\n")
    with pytest.raises(ValueError, match="no rows"):
        curves.load_metrics(tmp_path / "empty.csv")
    (tmp_path / "long.csv").write_text("episodes,success_rate\n1,0.5\n2,0.5,7\n")
    with pytest.raises(ValueError, match="line 3 has 3 cells, more than the 2 columns"):
        curves.load_metrics(tmp_path / "long.csv")
    metrics = {"episodes": np.arange(3.0), "env_steps": np.arange(3.0)}
    with pytest.raises(ValueError, match="wall_time_s"):
        curves.plot_training_curves(metrics)
    with pytest.raises(ValueError, match="params/"):
        curves.plot_parameter_stats(metrics)


def test_cli_writes_to_out_and_leaves_the_run_dir_alone(run_dir, tmp_path, capsys):
    run = copy_run(run_dir, tmp_path)
    out = tmp_path / "elsewhere"
    code = evaluate.main(["--run-dir", str(run), "--episodes", str(EPISODES),
                          "--checkpoint", "best", "--baselines", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    written = json.loads((out / "eval.json").read_text())
    assert (written["run_dir"], written["policy_dir"], written["out_dir"]) == (
        str(run), None, str(out))
    assert json.loads((out / "eval_5uav.json").read_text()) == written
    for name in ("trajectory_5uav.png", "training_curves.png", "parameter_stats.png"):
        assert (out / "figures" / name).read_bytes()[:4] == b"\x89PNG"
    assert not (run / "eval.json").exists() and not (run / "figures").exists()


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_evaluation_keys_differ_from_every_key_training_draws_at_init(seed):
    def data(keys):
        return {tuple(np.asarray(jax.random.key_data(key)).tolist()) for key in keys}

    init_keys = list(jax.random.split(jax.random.key(seed), 3))  # `Trainer.init`'s split
    training = [jax.random.key(seed), *init_keys,
                *(key for init_key in init_keys for key in jax.random.split(init_key))]
    assert not data(evaluation_keys(seed)) & data(training)
    assert len(data(evaluation_keys(seed))) == 2


def test_two_checkpoints_of_one_network_share_one_compiled_rollout(rollout_traces):
    env, params = uavdef_jax.make()
    config = load_config(PAPER)
    policies = []
    for _ in range(2):  # two loads build two agents
        agent = make_ddpg(config.agent, (params.accel_tangential_max, params.accel_normal_max),
                          num_neighbours=params.num_neighbours)
        policies.append(GreedyPolicy(agent.actor))
    fresh = agent.init(jax.random.key(1), params.observation_dim).actor_params
    saturated = jax.tree.map(lambda leaf: 100 * leaf, fresh)  # acts at the bounds
    outcomes = [run_episodes(env, policy, params, jax.random.key(0), 9, policy_params=p)
                for policy, p in zip(policies, (fresh, saturated), strict=True)]
    assert len(rollout_traces) == 1
    assert hash(policies[0]) == hash(policies[1]) and policies[0] == policies[1]
    assert outcomes[1].at_bound.mean() > outcomes[0].at_bound.mean() + 0.5


def test_each_slot_plays_the_first_episode_that_env_step_plays_from_the_same_keys():
    """`run_episodes` steps without the auto-reset that it never reads: its outcomes are
    those of `env.step` (with the auto-reset) on the keys it draws, until each slot's
    first episode ends."""
    from uavdef_jax.baselines import get_policy

    env, params = uavdef_jax.make()
    policy, key = get_policy("intercept"), jax.random.key(6)
    played = run_episodes(env, policy, params, key, EPISODES)

    @jax.jit
    def with_env_step(key):
        reset_keys = jax.random.split(key, EPISODES + 1)
        obs, state = jax.vmap(env.reset, (0, None))(reset_keys[1:], params)

        def cycle(carry, _):
            obs, state, key, outcome, length = carry
            key, act_key, step_key = jax.random.split(key, 3)
            action = jax.vmap(policy, (0, 0, None))(jax.random.split(act_key, EPISODES), obs,
                                                    params)
            obs, state, _, _, _, info = jax.vmap(env.step, (0, 0, 0, None))(
                jax.random.split(step_key, EPISODES), state, action, params)
            first = (outcome == 0) & (info["outcome"] != 0)
            return (obs, state, key, jnp.where(first, info["outcome"], outcome),
                    jnp.where(first, info["episode_length"], length)), None

        zeros = jnp.zeros(EPISODES, jnp.int32)
        start = (obs, state, reset_keys[0], zeros, zeros)
        return jax.lax.scan(cycle, start, None, length=int(params.max_steps))[0][3:]

    outcome, length = with_env_step(key)
    np.testing.assert_array_equal(played.outcome, np.asarray(outcome))
    np.testing.assert_array_equal(played.length, np.asarray(length))
    assert len(set(played.length.tolist())) > 1  # episodes of different lengths
