"""The figures command (`uavdef_jax.experiments.figures`) on a tiny real 2-seed sweep;
`viz.results` and `viz.animation`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest
from PIL import Image
from tiny_runs import copy_run, shared_run

import uavdef_jax
from uavdef_jax.baselines import get_policy
from uavdef_jax.evaluation import Trajectory, paper_figures
from uavdef_jax.evaluation.export import export_policy
from uavdef_jax.experiments import figures
from uavdef_jax.viz.animation import animate_trajectory, frame_indices, shots_between
from uavdef_jax.viz.results import plot_swarm_size, seed_band, time_to_threshold

CONFIG = Path(__file__).parents[1] / "configs" / "default.yaml"
EXPECTED = {
    "episode_reward.png", "success_rate.png", "sample_efficiency.png", "layer_stats_actor.png",
    "layer_stats_critic.png", "swarm_size.png", "episode_5uav.gif", "time_to_threshold.md",
    *(f"trajectory_{n}uav_{law}.png" for n in (5, 30)
      for law in ("pure_pursuit", "collision_course")),
}
NAN = math.nan


def summary(success: float, crashes: float) -> dict:
    """A `summarize_outcomes`-shaped dict of 100 episodes."""
    wins = round(100 * success)
    return {"episodes": 100, "success_rate": success,
            "success_ci95": [max(success - 0.05, 0.0), min(success + 0.05, 1.0)],
            "outcomes": {"enemy_destroyed": wins, "target_destroyed": 100 - wins, "crash": 0,
                         "timeout": 0},
            "mean_episode_length": 60.0, "crashed_uavs_per_episode": crashes,
            "per_guidance": {}}


def fake_sweep_eval(sizes=(5, 10, 30), seeds=(0, 1)) -> dict:
    """A `sweep_eval.json` as the swarm-size evaluation writes it (made-up numbers)."""
    def size_entry(n):
        per_seed = {str(s): summary(0.9 - 0.01 * s, 0.1 * s) for s in seeds}
        return {"mean_success": 0.895, "seed_std": 0.007, "t_ci95": [0.83, 0.96],
                "pooled": summary(0.895, 0.05), "seeds": per_seed}

    baselines = {"intercept": summary(0.7, 0.0), "pursuit": summary(0.5, 0.2),
                 "random": summary(0.01, 2.0)}
    return {"episodes": 100, "seeds": list(seeds), "checkpoint": "best",
            "sizes": {str(n): size_entry(n) for n in sizes},
            "baselines": {str(n): baselines for n in sizes}}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A copy of the canonical tiny run of seeds 0 and 1, with a fake sweep_eval.json."""
    path = copy_run(shared_run("seeds"), tmp_path_factory.mktemp("figures") / "sweep")
    (path / figures.SWEEP_EVAL_FILE).write_text(json.dumps(fake_sweep_eval()))
    return path


@pytest.fixture(scope="module")
def out(sweep):
    out = sweep.parent / "out"
    argv = ["--sweep", str(sweep), "--policy", str(sweep / "seed_0"), "--out", str(out),
            "--search-keys", "2"]
    assert figures.main(argv) == 0
    return out


def test_every_figure_is_written(out):
    assert {p.name for p in out.iterdir()} == EXPECTED
    for name in EXPECTED:
        assert (out / name).stat().st_size > 0, name
        if name.endswith(".png"):
            with Image.open(out / name) as image:
                assert image.format == "PNG" and min(image.size) > 100
    table = (out / "time_to_threshold.md").read_text().splitlines()
    assert len(table) == 2 + 2 * 2  # header, rule, 2 thresholds x 2 seeds


def test_the_gif_is_small_and_animated(out):
    path = out / "episode_5uav.gif"
    assert path.stat().st_size < 2 * 2**20
    with Image.open(path) as gif:
        assert 2 <= gif.n_frames <= 100


def trajectory(steps: int, num_uavs: int = 3) -> Trajectory:
    """A straight-line episode of `steps` cycles; UAV 0 fires every 7th step."""
    t = np.arange(steps + 1, dtype=np.float64)[:, None]
    uavs = np.stack([np.concatenate([10 + 0.5 * t, 10 + 5.0 * i + 0 * t], axis=1)
                     for i in range(num_uavs)], axis=1)
    fired = np.zeros((steps + 1, num_uavs), bool)
    fired[7::7, 0] = True
    return Trajectory(uav_pos=uavs, enemy_pos=np.concatenate([80 - 0.5 * t, 80 - 0.5 * t], 1),
                      target_pos=np.concatenate([20 + 0.2 * t, 15 + 0 * t], 1), fired=fired,
                      outcome=1, guidance=0, attack_radius=3.0, field_size=100.0)


@pytest.mark.parametrize(("steps", "max_frames", "frames"), [(30, 100, 31), (60, 20, 20)])
def test_animate_trajectory_writes_one_frame_per_shown_step(tmp_path, steps, max_frames,
                                                            frames):
    path = animate_trajectory(trajectory(steps), tmp_path / "a.gif", max_frames=max_frames)
    with Image.open(path) as gif:
        assert gif.n_frames == frames


def test_frames_keep_both_ends_and_subsampling_hides_no_shot():
    frames = frame_indices(151, 40)
    assert frames[0] == 0 and frames[-1] == 150 and len(np.unique(frames)) == 40
    fired = trajectory(150).fired
    shots = shots_between(fired, frames)
    assert shots[:, 0].sum() == fired[:, 0].sum() == 150 // 7  # one per frame at most here
    assert not shots[:, 1:].any()
    with pytest.raises(ValueError, match="max_frames"):
        frame_indices(10, 1)


def test_find_episode_fixes_the_guidance_law_and_prefers_a_win():
    env, params = uavdef_jax.make()
    policy = get_policy("intercept")
    for code, law in enumerate(("pure_pursuit", "collision_course")):
        found = paper_figures.find_episode(env, policy, params, jax.random.key(0), law, num_keys=3)
        assert found.guidance == code and found.outcome == 1  # intercept wins most episodes
    with pytest.raises(ValueError, match="guidance"):
        paper_figures.find_episode(env, policy, params, jax.random.key(0), "zigzag")


def metrics(greedy, episodes, updates, wall):
    n = len(greedy)
    return {"chunk": np.arange(1.0, n + 1), "greedy_success_rate": np.array(greedy, float),
            "episodes": np.array(episodes, float), "updates": np.array(updates, float),
            "wall_time_s": np.array(wall, float)}


def test_time_to_threshold_finds_the_first_chunk_at_or_above():
    by_seed = {0: metrics([0.5, NAN, 0.95, 0.99, 0.97], [10, 20, 30, 40, 50], [0, 5, 9, 13, 17],
                          [1.5, 3.0, 4.5, 6.0, 7.5]),
               3: metrics([NAN, 0.96, 0.2, 1.0, NAN], [12, 24, 36, 48, 60], [1, 2, 3, 4, 5],
                          [2.0, 4.0, 6.0, 8.0, 10.0])}
    assert time_to_threshold(by_seed, 0.95) == {
        0: {"chunk": 3, "wall_time_s": 4.5, "episodes": 30, "updates": 9},
        3: {"chunk": 2, "wall_time_s": 4.0, "episodes": 24, "updates": 2}}
    at_99 = time_to_threshold(by_seed, 0.99)
    assert at_99[0] == {"chunk": 4, "wall_time_s": 6.0, "episodes": 40, "updates": 13}
    assert at_99[3]["episodes"] == 48
    never = time_to_threshold(by_seed, 1.01)
    assert never == {s: dict.fromkeys(("chunk", "wall_time_s", "episodes", "updates"))
                     for s in (0, 3)}
    with pytest.raises(ValueError, match="updates"):
        time_to_threshold({0: {k: v for k, v in by_seed[0].items() if k != "updates"}}, 0.5)


def test_seed_band_interpolates_on_the_common_range():
    by_seed = {0: {"x": np.array([0.0, 10.0, 20.0]), "y": np.array([0.0, 1.0, NAN])},
               1: {"x": np.array([5.0, 15.0]), "y": np.array([1.0, 1.0])}}
    grid, mean, low, high = seed_band(by_seed, "x", "y", num_points=3)
    np.testing.assert_allclose(grid, [5.0, 7.5, 10.0])
    np.testing.assert_allclose(low, [0.5, 0.75, 1.0])
    np.testing.assert_allclose(high, [1.0, 1.0, 1.0])
    np.testing.assert_allclose(mean, [0.75, 0.875, 1.0])
    empty = seed_band({0: {"x": np.array([1.0]), "y": np.array([NAN])}}, "x", "y")
    assert all(a.size == 0 for a in empty)


def test_swarm_size_plot_names_what_the_eval_lacks():
    plot_swarm_size(fake_sweep_eval(sizes=(5,), seeds=(0,)))
    broken = fake_sweep_eval()
    del broken["sizes"]["10"]["t_ci95"]
    with pytest.raises(ValueError, match="size 10 lacks t_ci95"):
        plot_swarm_size(broken)
    with pytest.raises(ValueError, match="sizes"):
        plot_swarm_size({"episodes": 1})


def run_cli(sweep: Path, policy: Path, out: Path, capsys, sweep_eval: Path | None = None):
    argv = ["--sweep", str(sweep), "--policy", str(policy), "--out", str(out),
            "--search-keys", "1"]
    code = figures.main(argv + ([] if sweep_eval is None else ["--sweep-eval", str(sweep_eval)]))
    return code, capsys.readouterr().err


def test_a_sweep_without_seed_dirs_fails_clearly(tmp_path, sweep, capsys):
    code, err = run_cli(tmp_path, sweep / "seed_0", tmp_path / "out", capsys)
    assert code == 2 and "holds no seed_<seed> run dirs" in err
    code, err = run_cli(tmp_path / "nowhere", sweep / "seed_0", tmp_path / "out", capsys)
    assert code == 2 and "does not exist" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("content", "message"), [
    (None, "does not exist"), ("", "no rows"), ("chunk,episodes\n1,abc\n", "could not convert"),
    ("chunk,episodes\n1,2\n", "lack the column"),
    ("chunk,episodes\n1,2,3\n", "line 2 has 3 cells, more than the 2 columns of its header"),
])
def test_missing_or_unreadable_metrics_fail_clearly(tmp_path, sweep, capsys, content, message):
    (tmp_path / "seed_4").mkdir()
    if content is not None:
        (tmp_path / "seed_4" / "metrics.csv").write_text(content)
    code, err = run_cli(tmp_path, sweep / "seed_0", tmp_path / "out", capsys)
    assert code == 2 and "seed 4" in err and message in err
    assert err.startswith("uavdef-figures: error: ") and err.count("\n") == 1


def test_an_out_dir_that_would_change_a_run_or_a_file_is_refused(tmp_path, sweep, capsys):
    run = sweep / "seed_0"
    before = {path: path.stat().st_mtime_ns for path in run.rglob("*")}
    (tmp_path / "notes.txt").write_text("mine")
    for out, message in [(run / "best_policy", "which only training writes"),
                         (run / "checkpoints" / "figures", "which only training writes"),
                         (tmp_path / "notes.txt", "is a file; figures writes its files")]:
        code, err = run_cli(sweep, run, out, capsys)
        assert code == 2 and err.startswith(f"uavdef-figures: error: output dir {str(out)!r}")
        assert message in err
    assert {path: path.stat().st_mtime_ns for path in run.rglob("*")} == before
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_bad_sweep_eval_or_policy_fail_clearly(tmp_path, sweep, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code, err = run_cli(sweep, sweep / "seed_0", tmp_path / "out", capsys, sweep_eval=bad)
    assert code == 2 and "cannot read the sweep eval" in err
    code, err = run_cli(sweep, tmp_path / "nowhere", tmp_path / "out", capsys)
    assert code == 2 and "does not exist" in err
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text((sweep / "seed_0" / "config.yaml").read_text())
    code, err = run_cli(sweep, tmp_path / "run", tmp_path / "out", capsys)
    assert code == 2 and "holds no best policy" in err
    (tmp_path / "run" / "policy").mkdir()  # now an exported policy dir, but an empty one
    code, err = run_cli(sweep, tmp_path / "run", tmp_path / "out", capsys)
    assert code == 2 and "is partial" in err
    assert not (tmp_path / "out").exists()


def test_an_exported_policy_without_sweep_eval_skips_only_the_swarm_figure(tmp_path, sweep,
                                                                          capsys, monkeypatch):
    monkeypatch.setattr(paper_figures, "TRAJECTORY_SIZES", (5,))  # spare the 30-UAV compile
    policy = export_policy(sweep / "seed_1", tmp_path / "policy")
    code, err = run_cli(sweep, policy, tmp_path / "out", capsys,
                        sweep_eval=tmp_path / "absent.json")
    assert code == 0 and "swarm_size.png skipped" in err
    skipped = {"swarm_size.png", *(name for name in EXPECTED if "30uav" in name)}
    assert {p.name for p in (tmp_path / "out").iterdir()} == EXPECTED - skipped
