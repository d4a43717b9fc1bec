"""Multi-seed evaluation (`sweep_eval`), seed statistics and the ablation runner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uavdef_jax import ablations, sweep_eval
from uavdef_jax.config import load_config, save_config
from uavdef_jax.evaluate import evaluate_run
from uavdef_jax.evaluation.stats import seed_spread, student_t_975
from uavdef_jax.training.runner import run_training

DEFAULT = Path(__file__).parents[1] / "configs" / "default.yaml"
TINY = ["train.num_envs=8", "train.total_env_steps=400", "train.warmup_env_steps=80",
        "train.num_chunks=2", "train.greedy_eval_episodes=8",
        "agent.actor_hidden=[16, 16]", "agent.critic_hidden=[16, 16]",
        "replay.capacity=1024", "replay.batch_size=16"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "tiny"
    run_training(load_config(DEFAULT, TINY), path, progress=False, seeds=[0, 3])
    return path


def test_student_t_quantiles():
    assert student_t_975(1) == pytest.approx(12.706)
    assert student_t_975(4) == pytest.approx(2.776)
    assert student_t_975(20) == pytest.approx(2.086, abs=2e-3)
    assert student_t_975(1000) == pytest.approx(1.962, abs=2e-3)
    with pytest.raises(ValueError, match="dof"):
        student_t_975(0)


def test_seed_spread_by_hand():
    spread = seed_spread([0.90, 0.94, 0.98])
    assert spread["mean"] == pytest.approx(0.94)
    assert spread["std"] == pytest.approx(0.04)
    half = 4.303 * 0.04 / np.sqrt(3)
    assert spread["t_ci95"] == pytest.approx([0.94 - half, min(1.0, 0.94 + half)])
    assert seed_spread([0.5])["t_ci95"] == [0.5, 0.5]
    with pytest.raises(ValueError, match="at least one"):
        seed_spread([])


def test_each_seed_scores_as_the_single_run_evaluator_and_the_sweep_aggregates(sweep, capsys):
    assert sweep_eval.main(["--run-dir", str(sweep), "--num-uavs", "7", "--episodes", "24",
                            "--baselines", "pursuit"]) == 0
    assert sweep_eval.main(["--run-dir", str(sweep), "--num-uavs", "5", "--episodes", "24",
                            "--baselines", "pursuit"]) == 0
    table = capsys.readouterr().out
    assert "| 5 | 24 |" in table and "| 7 | 24 |" in table and "pursuit" in table
    result = json.loads((sweep / sweep_eval.SWEEP_EVAL_FILE).read_text())
    assert result["seeds"] == [0, 3] and list(result["sizes"]) == ["5", "7"]
    for size in ("5", "7"):
        assert result["sizes"][size]["episodes"] == 24
        entry = result["sizes"][size]
        rates = [entry["seeds"][s]["success_rate"] for s in ("0", "3")]
        assert entry["mean_success"] == pytest.approx(np.mean(rates))
        assert entry["pooled"]["episodes"] == 48
        assert entry["pooled"]["outcomes"]["enemy_destroyed"] == round(24 * sum(rates))
        assert set(result["baselines"][size]) == {"pursuit"}
    single = evaluate_run(sweep / "seed_3", num_uavs=7, episodes=24, checkpoint="best",
                          figures=False, baselines=["pursuit"])
    assert single["learned"] == result["sizes"]["7"]["seeds"]["3"]
    assert single["baselines"]["pursuit"] == result["baselines"]["7"]["pursuit"]


def test_sweep_eval_bad_input_names_the_problem(tmp_path, sweep, capsys):
    assert sweep_eval.main(["--run-dir", str(tmp_path)]) == 2
    assert "no seed_<s> runs" in capsys.readouterr().err
    assert sweep_eval.main(["--run-dir", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        sweep_eval.main(["--run-dir", str(sweep), "--episodes", "0"])
    assert exit_info.value.code == 2


def test_every_ablation_is_one_valid_change_of_the_default_config():
    base = load_config(DEFAULT)
    for name, (description, overrides) in ablations.VARIANTS.items():
        config = load_config(DEFAULT, list(overrides))
        assert description
        assert (config == base) == (name == "base"), name


def test_an_ablation_variant_trains_once_and_is_evaluated(tmp_path, monkeypatch):
    tiny = tmp_path / "tiny.yaml"
    config = load_config(DEFAULT, TINY)
    save_config(config, tiny)
    result = ablations.run_variant("tanh_critic", tmp_path / "out", [0, 1], 400, 16, tiny,
                                   progress=False)
    assert result["pooled"]["episodes"] == 32
    saved = load_config(tmp_path / "out" / "tanh_critic" / "seed_1" / "config.yaml")
    assert saved.agent.critic_output == "tanh" and saved.train.seed == 1
    metrics = (tmp_path / "out" / "tanh_critic" / "seed_0" / "metrics.csv").read_text()

    def no_training(*args, **kwargs):
        raise AssertionError("a finished variant was trained again")

    monkeypatch.setattr(ablations, "run_training", no_training)
    again = ablations.run_variant("tanh_critic", tmp_path / "out", [0, 1], 400, 16, tiny,
                                  progress=False)
    assert again["seeds"] == result["seeds"]
    assert (tmp_path / "out" / "tanh_critic" / "seed_0" / "metrics.csv").read_text() == metrics
    assert "tanh_critic" in ablations.format_table({"tanh_critic": again})
