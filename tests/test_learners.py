"""The learner comparison (`uavdef_jax.experiments.learners`) on hand-written metrics."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from PIL import Image

from uavdef_jax.experiments import learners

COLUMNS = ("chunk", "env_steps", "wall_time_s", "greedy_success_rate")


def write_metrics(run_dir: Path, rows) -> Path:
    """A metrics.csv of `rows` (env_steps, wall_time_s, greedy), one chunk each."""
    run_dir.mkdir(parents=True)
    with open(run_dir / "metrics.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(COLUMNS)
        writer.writerows((chunk, *row) for chunk, row in enumerate(rows, start=1))
    return run_dir


def write_evaluation(run_dir: Path, success_rate: float, episodes: int = 10000) -> None:
    """The fields of an eval.json that the comparison reads."""
    report = {"num_uavs": 5, "scenario": None, "episodes": episodes,
              "learned": {"episodes": episodes, "success_rate": success_rate}}
    (run_dir / "eval.json").write_text(json.dumps(report))


@pytest.fixture
def runs(tmp_path):
    """A 2-seed learner (seed 1 never reaches 99%) and a 1-run learner that never
    reaches 95%."""
    write_metrics(tmp_path / "fast" / "seed_0", [(1e6, 100.0, 0.90), (2e6, 200.0, 0.96),
                                                 (3e6, 300.0, 0.995)])
    write_metrics(tmp_path / "fast" / "seed_1", [(1e6, 120.0, 0.95), (2e6, 240.0, 0.97),
                                                 (3e6, 360.0, 0.98)])
    write_metrics(tmp_path / "slow", [(1e6, 50.0, 0.5), (2e6, 100.0, 0.8)])
    return tmp_path


def test_the_table_and_figure_compare_the_learners(runs, capsys):
    out = runs / "out"
    assert learners.main(["--run", f"FAST={runs / 'fast'}", "--run", f"SLOW={runs / 'slow'}",
                          "--out", str(out)]) == 0
    assert str(out / "learners.png") in capsys.readouterr().out
    with Image.open(out / "learners.png") as image:
        assert image.size[0] > 800
    table = (out / "learners.md").read_text().splitlines()
    # FAST: last greedy (0.995 + 0.98) / 2, best (0.995 + 0.98) / 2; 95% at 2M/200 s and
    # 1M/120 s (mean 1.5M, 160 s); 99% only by seed 0 at 3M, 300 s; 100 us per env step
    # for seed 0 and 120 for seed 1.
    assert table[2] == ("| FAST | 2 | 0.988 | 0.988 | 1.50M (2/2) | 160 s (2/2) | "
                        "3.00M (1/2) | 300 s (1/2) | 110 | not evaluated |")
    assert table[3] == ("| SLOW | 1 | 0.800 | 0.800 | never | never | never | never | 50 "
                        "| not evaluated |")


def test_evaluated_seeds_give_an_iqm_with_its_bootstrap_interval(runs):
    write_evaluation(runs / "fast" / "seed_0", 0.99)
    write_evaluation(runs / "fast" / "seed_1", 0.98)
    write_evaluation(runs / "slow", 0.9)
    table = learners.learner_table(
        {name: learners.load_learner_metrics(runs / name) for name in ("fast", "slow")},
        {name: learners.load_learner_evaluations(runs / name) for name in ("fast", "slow")})
    # Two seeds: the IQM keeps both (mean 98.5%); resamples of two runs are 98%, 98.5% or
    # 99% with chances 1/4, 1/2, 1/4, so the 2.5th and 97.5th percentiles are 98% and 99%.
    assert table.splitlines()[2].endswith("| 98.50% [98.00, 99.00] |")
    assert table.splitlines()[3].endswith("| 90.00% [90.00, 90.00] |")


def test_evaluations_of_different_settings_are_refused(runs, capsys):
    write_evaluation(runs / "fast" / "seed_0", 0.99)
    write_evaluation(runs / "fast" / "seed_1", 0.98, episodes=2048)
    assert learners.main(["--run", f"FAST={runs / 'fast'}", "--out", str(runs / "out")]) == 2
    assert "evaluate different settings" in capsys.readouterr().err
    assert not (runs / "out").exists()


def test_a_run_that_is_not_name_equals_dir_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        learners.main(["--run", "IPPO"])
    assert exit_.value.code == 2
    assert "'IPPO' is not NAME=DIR" in capsys.readouterr().err


@pytest.mark.parametrize(("args", "message"), [
    (["--run", "A={slow}", "--run", "A={fast}"], "--run names must differ"),
    (["--run", "A={missing}"], "holds no seed_<seed> run dirs"),
    (["--run", "A={broken}"], "lack the column(s) ['wall_time_s']"),
])
def test_bad_runs_fail_clearly_and_write_nothing(runs, capsys, args, message):
    broken = runs / "broken"
    broken.mkdir()
    (broken / "metrics.csv").write_text("chunk,env_steps,greedy_success_rate\n1,10,0.5\n")
    (runs / "missing").mkdir()
    paths = {name: runs / name for name in ("slow", "fast", "missing", "broken")}
    assert learners.main([arg.format(**paths) for arg in args]
                         + ["--out", str(runs / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (runs / "out").exists()
