"""The learner comparison (`uavdef_jax.experiments.learners`) on hand-written metrics."""

from __future__ import annotations

import csv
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
                        "3.00M (1/2) | 300 s (1/2) | 110 |")
    assert table[3] == "| SLOW | 1 | 0.800 | 0.800 | never | never | never | never | 50 |"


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
