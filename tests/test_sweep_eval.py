"""Multi-seed evaluation (`sweep_eval`), seed statistics and the ablation sweep."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import copy_run, shared_run

from uavdef_jax.config import load_config
from uavdef_jax.evaluation.run import evaluate_run
from uavdef_jax.evaluation.stats import seed_spread, student_t_975
from uavdef_jax.evaluation.sweep_eval import evaluate_sweep
from uavdef_jax.experiments import sweep_eval
from uavdef_jax.experiments.sweep import load_sweep

DEFAULT = Path(__file__).parents[1] / "configs" / "default.yaml"
ABLATIONS = Path(__file__).parents[1] / "configs" / "sweeps" / "ablations.yaml"


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A copy of the canonical tiny run of seeds 0 and 1."""
    return copy_run(shared_run("seeds"), tmp_path_factory.mktemp("sweep") / "tiny")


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
    assert sweep_eval.main(["--run-dir", str(sweep), "--num-uavs", "7", "--episodes", "16",
                            "--baselines", "pursuit"]) == 0
    assert sweep_eval.main(["--run-dir", str(sweep), "--num-uavs", "5", "--episodes", "16",
                            "--baselines", "pursuit"]) == 0
    table = capsys.readouterr().out
    assert "| 5 | 16 |" in table and "| 7 | 16 |" in table and "pursuit" in table
    result = json.loads((sweep / sweep_eval.SWEEP_EVAL_FILE).read_text())
    assert result["seeds"] == [0, 1] and list(result["sizes"]) == ["5", "7"]
    for size in ("5", "7"):
        assert result["sizes"][size]["episodes"] == 16
        entry = result["sizes"][size]
        rates = [entry["seeds"][s]["success_rate"] for s in ("0", "1")]
        assert entry["mean_success"] == pytest.approx(np.mean(rates))
        assert entry["pooled"]["episodes"] == 32
        assert entry["pooled"]["outcomes"]["enemy_destroyed"] == round(16 * sum(rates))
        assert set(result["baselines"][size]) == {"pursuit"}
    single = evaluate_run(sweep / "seed_1", num_uavs=7, episodes=16, checkpoint="best",
                          figures=False, baselines=["pursuit"])
    assert single["learned"] == result["sizes"]["7"]["seeds"]["1"]
    assert single["baselines"]["pursuit"] == result["baselines"]["7"]["pursuit"]


def test_the_seeds_of_a_run_share_one_compiled_rollout(sweep, tmp_path, rollout_traces):
    """Two seeds at two swarm sizes: one trace per size (the seeds' parameters are data)."""
    run_dir = shutil.copytree(sweep, tmp_path / "run")  # sweep_eval.json stays out of `sweep`
    result = evaluate_sweep(run_dir, [6, 9], episodes=11, baselines=[])
    assert result["seeds"] == [0, 1] and len(rollout_traces) == 2


def test_sweep_eval_bad_input_names_the_problem(tmp_path, sweep, capsys):
    assert sweep_eval.main(["--run-dir", str(tmp_path)]) == 2
    assert "no seed_<seed> run dirs" in capsys.readouterr().err
    assert sweep_eval.main(["--run-dir", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        sweep_eval.main(["--run-dir", str(sweep), "--episodes", "0"])
    assert exit_info.value.code == 2


def test_every_ablation_is_one_valid_change_of_the_default_config():
    sweep = load_sweep(ABLATIONS)
    base = load_config(DEFAULT)
    for variant in sweep.variants:
        assert variant.about, variant.name
        assert (variant.config == base) == (variant.name == "base"), variant.name
