"""`train.py`: run dirs, checkpoints, resume, and bad input (faults: test_faults.py)."""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys

import pytest
from tiny_runs import ROOT, copy_run, learning_columns, metrics_rows, shared_run, tiny_args

import train
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.checkpoint import read_meta, resolve_checkpoint

_tiny, _rows, _learning_columns = tiny_args, metrics_rows, learning_columns


@pytest.fixture(scope="module")
def finished_run():
    return shared_run("single")


def test_a_budget_too_small_to_learn_is_warned_about_on_the_command_line(finished_run):
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        assert train.main(_tiny(finished_run)) == 2  # the run dir is taken: nothing trains
    assert "train.py: warning: the run does only" in stderr.getvalue()
    assert "raise train.replay_ratio" in stderr.getvalue()


def test_a_run_writes_config_metrics_and_checkpoints(finished_run):
    rows = _rows(finished_run)
    assert len(rows) == 4 and [int(r["chunk"]) for r in rows] == [1, 2, 3, 4]
    for column in ("env_steps", "episodes", "return_mean", "success_rate",
                   "pure_pursuit/enemy_destroyed", "collision_course/target_destroyed",
                   "episode_length_mean", "critic_loss", "actor_loss", "q_mean", "noise_sigma",
                   "params/actor/Dense_0/kernel/mean", "params/target_critic/Dense_2/bias/var"):
        assert column in rows[0], column
    assert int(rows[-1]["env_steps"]) == 800 and int(rows[-1]["updates"]) > 0
    assert (finished_run / "config.yaml").exists()
    assert sorted(p.name for p in (finished_run / "checkpoints").iterdir()) == ["2", "4"]


def test_greedy_success_is_logged_and_the_best_policy_kept(finished_run):
    greedy = [float(row["greedy_success_rate"]) for row in _rows(finished_run)]
    episodes = 16  # train.greedy_eval_episodes: each rate is a whole number of episodes
    assert all(g * episodes == round(g * episodes) and 0 <= g <= 1 for g in greedy)
    assert len(set(greedy)) > 1, greedy  # the policy changes between chunks
    best = resolve_checkpoint(finished_run, "best")
    meta = read_meta(best)
    assert meta["greedy_success_rate"] == pytest.approx(max(greedy))
    assert greedy.index(max(greedy)) + 1 == meta["chunks"] == int(best.name)


def test_uniform_replay_runs_checkpoint_and_resume(tmp_path):
    run_dir = tmp_path / "uniform"
    args = _tiny(run_dir, chunks=2, every=1) + ["--set", "replay.kind=uniform",
                                                "--set", "replay.staging=false"]
    assert train.main(args) == 0
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["1", "2"]
    assert train.main(args + ["--resume"]) == 0


def test_a_resumed_run_traces_each_chunk_program_once(finished_run, tmp_path):
    """Killed after chunk 2's checkpoint and resumed in the same process: the resume
    reuses the compiled chunk, initial state and greedy evaluation (one trace each),
    and a fresh run and a resume share one executable of each (a restored state is
    laid out as a fresh one)."""
    from uavdef_jax.config import load_config
    from uavdef_jax.training import runner

    run_dir = copy_run(finished_run, tmp_path / "run")
    shutil.rmtree(run_dir / "checkpoints" / "4")
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0  # traced here, if not by the fixture
    traced = dict(runner.TRACE_COUNTS)
    assert {"chunk", "init", "greedy_eval"} <= set(traced)
    shutil.rmtree(run_dir / "checkpoints" / "4")
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert train.main(_tiny(tmp_path / "seed1") + ["--seed", "1"]) == 0
    assert dict(runner.TRACE_COUNTS) == traced
    config = load_config(run_dir / "config.yaml")
    assert runner.chunk_runner(config, (), batched=False)._cache_size() == 1
    assert runner.compile_greedy_eval(runner.make_trainer(config))._cache_size() == 1
    assert _learning_columns(_rows(run_dir)) == _learning_columns(_rows(finished_run))
    assert _learning_columns(_rows(tmp_path / "seed1")) != _learning_columns(_rows(run_dir))


def test_resuming_a_finished_run_changes_nothing(finished_run, tmp_path):
    run_dir = copy_run(finished_run, tmp_path / "run")
    before = (run_dir / "metrics.csv").read_text()
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert (run_dir / "metrics.csv").read_text() == before


def test_an_existing_run_is_never_overwritten(finished_run, tmp_path, capsys):
    run_dir = copy_run(finished_run, tmp_path / "run")
    before = (run_dir / "metrics.csv").read_text()
    assert train.main(_tiny(run_dir)) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (run_dir / "metrics.csv").read_text() == before


def test_resume_needs_a_run_and_the_same_config(finished_run, tmp_path, capsys):
    assert train.main(_tiny(tmp_path / "nothing") + ["--resume"]) == 2
    assert "holds no run" in capsys.readouterr().err
    run_dir = copy_run(finished_run, tmp_path / "run")
    assert train.main(_tiny(run_dir) + ["--resume", "--set", "agent.gamma=0.5"]) == 2
    err = capsys.readouterr().err
    assert "config differs" in err and "agent.gamma: 0.99 (saved) vs 0.5 (given)" in err


def test_partial_or_missing_checkpoints_give_clear_errors(finished_run, tmp_path, capsys):
    run_dir = copy_run(finished_run, tmp_path / "partial")
    shutil.rmtree(run_dir / "checkpoints" / "4" / "state")
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert "partial" in err and "state" in err
    shutil.rmtree(run_dir / "checkpoints")  # 4 rows: checkpoint 2 had been written
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    assert "expected checkpoint 2 (or a later one)" in capsys.readouterr().err
    lines = (run_dir / "metrics.csv").read_text().splitlines(keepends=True)
    (run_dir / "metrics.csv").write_text("".join(lines[:3]))  # killed writing checkpoint 2
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert _learning_columns(_rows(run_dir)) == _learning_columns(_rows(finished_run))


def _lose_checkpoints(run_dir, how):
    """`run_dir`'s checkpoints gone as `how` leaves them."""
    checkpoints = run_dir / "checkpoints"
    shutil.rmtree(checkpoints)
    if how == "empty dir":  # a disk that is not mounted
        checkpoints.mkdir()
    elif how == "dangling symlink":
        checkpoints.symlink_to(run_dir / "nowhere")
    elif how == "looping symlink":
        checkpoints.symlink_to(checkpoints)


@pytest.mark.parametrize("how", ["deleted", "empty dir", "dangling symlink", "looping symlink"])
def test_resume_refuses_when_the_checkpoints_metrics_record_are_gone(
        finished_run, tmp_path, capsys, monkeypatch, how):
    """metrics.csv records 4 chunks, so checkpoint 2 at least was complete: a resume
    refuses before it builds anything, and leaves metrics.csv and config.yaml as they were."""
    from uavdef_jax.training import runner

    run_dir = copy_run(finished_run, tmp_path / "run")
    _lose_checkpoints(run_dir, how)
    before = {name: (run_dir / name).read_bytes() for name in ("metrics.csv", "config.yaml")}
    monkeypatch.setattr(runner, "make_trainer", _never_called)
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "train.py: warning:" in err  # the budget warning
    assert (f"train.py: error: --resume: '{run_dir / 'metrics.csv'}' records 4 chunks but "
            f"'{run_dir / 'checkpoints'}' holds no complete checkpoint; expected checkpoint 2 "
            f"(or a later one). Nothing was changed") in err
    assert {name: (run_dir / name).read_bytes() for name in before} == before
    assert (run_dir / "checkpoints").is_symlink() == how.endswith("symlink")


def test_resume_refuses_metrics_shorter_than_the_checkpoint(finished_run, tmp_path, capsys):
    run_dir = copy_run(finished_run, tmp_path / "run")
    lines = (run_dir / "metrics.csv").read_text().splitlines(keepends=True)
    (run_dir / "metrics.csv").write_text("".join(lines[:2]))
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    assert (f"--resume: '{run_dir / 'metrics.csv'}' records 1 chunks but checkpoint "
            f"'{run_dir / 'checkpoints' / '4'}' covers 4; the metrics file does not belong "
            f"to this checkpoint. Nothing was changed") in capsys.readouterr().err
    assert (run_dir / "metrics.csv").read_text() == "".join(lines[:2])


def _never_called(*args, **kwargs):
    raise AssertionError("the run built a trainer")


LOCK_HOLDER = ("import fcntl, os, sys, time; lock = open(sys.argv[1], 'w'); "
               "fcntl.flock(lock, fcntl.LOCK_EX); lock.write(str(os.getpid())); lock.flush(); "
               "print('locked', flush=True); time.sleep(120)")


def test_a_second_process_in_the_run_dir_is_refused_naming_the_first(
        finished_run, tmp_path, capsys, monkeypatch):
    """Another process holds the run dir's lock: train.py (single seed, --seeds) refuses
    at once, naming its process id, before it builds anything. Once that process is
    killed, its lock file left behind no longer blocks."""
    from uavdef_jax.training import runner

    run_dir = copy_run(finished_run, tmp_path / "run")
    seeds = tmp_path / "seeds"
    seeds.mkdir()
    holders = [subprocess.Popen([sys.executable, "-c", LOCK_HOLDER, str(path / ".lock")],
                                stdout=subprocess.PIPE, text=True) for path in (run_dir, seeds)]
    try:
        assert all(holder.stdout.readline() == "locked\n" for holder in holders)
        make_trainer = runner.make_trainer
        monkeypatch.setattr(runner, "make_trainer", _never_called)
        for path, holder, extra in ((run_dir, holders[0], []),
                                    (seeds, holders[1], ["--seeds", "0", "1"])):
            assert train.main(_tiny(path) + extra + ["--resume"]) == 2
            assert (f"train.py: error: run dir '{path}' is in use by process {holder.pid} "
                    f"(it holds '{path / '.lock'}'); wait for it to end") in \
                capsys.readouterr().err
    finally:
        for holder in holders:
            holder.kill()
            holder.wait()
    monkeypatch.setattr(runner, "make_trainer", make_trainer)
    assert (run_dir / ".lock").read_text() == str(holders[0].pid)  # stale: nobody holds it
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert not (run_dir / ".lock").exists()


def test_corrupt_checkpoint_data_gives_a_clear_error(finished_run, tmp_path, capsys):
    run_dir = copy_run(finished_run, tmp_path / "corrupt")
    for path in (run_dir / "checkpoints" / "4" / "state").rglob("*"):
        if path.is_file() and path.stat().st_size > 0:
            path.write_bytes(b"garbage")
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert f"cannot restore 'state' from checkpoint '{run_dir / 'checkpoints' / '4'}'" in err


@pytest.mark.parametrize(("extra", "named"), [
    (["--set", "agent.gama=0.9"], "agent.gama"),
    (["--set", "replay.batch_size=0"], "replay.batch_size"),
    (["--set", "train.keep_checkpoints=0"], "train.keep_checkpoints=0 is invalid: must be > 0"),
    (["--num-envs", "0"], "train.num_envs"),
    (["--set", "env.params.attack_radius=9"], "attack_radius"),
    (["--config", "no/such/file.yaml"], "cannot read"),
])
def test_bad_config_input_is_named(tmp_path, capsys, extra, named):
    assert train.main(_tiny(tmp_path / "bad") + extra) == 2
    assert named in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_help_runs_without_jax_errors():
    result = subprocess.run([sys.executable, str(ROOT / "train.py"), "--help"], cwd=ROOT,
                            capture_output=True, text=True, env={**os.environ}, check=True)
    assert "--resume" in result.stdout and "--set" in result.stdout


def test_tensorboard_scalars_are_written_when_tensorboardx_is_installed(tmp_path, monkeypatch):
    written = []

    class FakeSummaryWriter:
        def __init__(self, logdir):
            written.append(("logdir", logdir))

        def add_scalar(self, name, value, step):
            written.append((name, value, step))

        def close(self):
            written.append(("closed",))

    monkeypatch.setitem(sys.modules, "tensorboardX", _fake_module(FakeSummaryWriter))
    run_dir = copy_run(shared_run("single"), tmp_path / "tb")
    shutil.rmtree(run_dir / "checkpoints" / "4")
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert written[0] == ("logdir", str(run_dir / "tensorboard")) and written[-1] == ("closed",)
    scalars = {(name, step) for name, _, step in (w for w in written if len(w) == 3)}
    assert ("success_rate", 600) in scalars and ("params/actor/Dense_0/kernel/var", 800) in scalars


def test_a_tensorboard_dir_that_cannot_be_made_stops_the_run_with_its_path(
        finished_run, tmp_path, monkeypatch, capsys):
    class RefusedSummaryWriter:
        def __init__(self, logdir):
            raise OSError(13, "Permission denied", logdir)

    monkeypatch.setitem(sys.modules, "tensorboardX", _fake_module(RefusedSummaryWriter))
    run_dir = copy_run(finished_run, tmp_path / "tb")
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert (f"train.py: error: cannot write '{run_dir / 'tensorboard'}': Permission denied; "
            f"the run stopped and the latest complete checkpoint, "
            f"'{run_dir / 'checkpoints' / '4'}', is intact") in err


def _fake_module(summary_writer):
    module = type(sys)("tensorboardX")
    module.SummaryWriter = summary_writer
    return module


def test_seeds_train_in_one_program_and_each_writes_a_complete_run(finished_run, tmp_path):
    sweep = copy_run(shared_run("seeds"), tmp_path / "sweep")
    for seed in (0, 1):
        run_dir = sweep / f"seed_{seed}"
        assert (run_dir / "config.yaml").exists()
        assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["2", "4"]
        assert read_meta(resolve_checkpoint(run_dir, "best"))["chunks"] >= 1
        assert f"seed: {seed}" in (run_dir / "config.yaml").read_text()
    seed0, seed1 = _rows(sweep / "seed_0"), _rows(sweep / "seed_1")
    assert len(seed0) == len(seed1) == 4
    assert [r["return_mean"] for r in seed0] != [r["return_mean"] for r in seed1]
    alone = _rows(finished_run)  # seed 0 trained alone: the same run, up to float error
    for vmapped, single in zip(seed0, alone, strict=True):
        for column in ("episodes", "updates", "env_steps"):
            assert vmapped[column] == single[column], column
        for column in ("return_mean", "critic_loss", "q_mean", "params/actor/Dense_0/kernel/var"):
            assert float(vmapped[column]) == pytest.approx(  # NaN: no episode ended in both
                float(single[column]), rel=1e-3, abs=1e-5, nan_ok=True), column
    before = (sweep / "seed_1" / "metrics.csv").read_text()
    assert train.main(_tiny(sweep) + ["--seeds", "0", "1", "--resume"]) == 0
    assert (sweep / "seed_1" / "metrics.csv").read_text() == before


@pytest.mark.parametrize("seeds, message", [
    (["--seeds", "1", "1"], "distinct seeds"),
    (["--seeds", "-1"], "distinct seeds"),
])
def test_bad_seed_lists_are_refused(tmp_path, capsys, seeds, message):
    assert train.main(_tiny(tmp_path / "bad") + seeds) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_seed_and_seeds_together_are_refused(tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        train.main(_tiny(tmp_path / "both") + ["--seed", "1", "--seeds", "2", "3"])
    assert exit_info.value.code == 2


class _Killed(BaseException):
    """Stands for a SIGKILL: nothing of the run catches it."""


def test_seeds_killed_between_their_saves_resume_from_the_chunk_they_share(
        tmp_path, capsys, monkeypatch):
    """With one kept checkpoint, a kill after seed 0 saved chunk 4 but before seed 1 did
    leaves chunk 2 with both (the members prune only once all have saved)."""
    whole = shared_run("seeds")
    sweep = tmp_path / "sweep"
    seeds = ["--seeds", "0", "1", "--set", "train.keep_checkpoints=1"]
    save = ckpt.save_checkpoint

    def killed_before_seed_1_saves_chunk_4(run_dir, chunk, *args, **kwargs):
        if chunk == 4 and run_dir.name == "seed_1":
            raise _Killed
        save(run_dir, chunk, *args, **kwargs)

    monkeypatch.setattr(ckpt, "save_checkpoint", killed_before_seed_1_saves_chunk_4)
    with pytest.raises(_Killed):
        train.main(_tiny(sweep) + seeds)
    monkeypatch.setattr(ckpt, "save_checkpoint", save)
    assert [ckpt.checkpoint_steps(sweep / f"seed_{s}") for s in (0, 1)] == [[2, 4], [2]]
    assert train.main(_tiny(sweep) + seeds + ["--resume"]) == 0
    for seed in (0, 1):
        assert ckpt.checkpoint_steps(sweep / f"seed_{seed}") == [4]
        assert _learning_columns(_rows(sweep / f"seed_{seed}")) == _learning_columns(
            _rows(whole / f"seed_{seed}"))
    shutil.rmtree(sweep / "seed_1" / "checkpoints")
    metrics = (sweep / "seed_0" / "metrics.csv").read_text()
    assert train.main(_tiny(sweep) + seeds + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert "the seeds hold no checkpoint of the same chunk" in err and "[[4], []]" in err
    assert (sweep / "seed_0" / "metrics.csv").read_text() == metrics


def test_a_progress_fn_gets_each_chunk_s_rows_as_metrics_csv_holds_them(tmp_path):
    from uavdef_jax.config import load_config
    from uavdef_jax.training.runner import run_training

    args = train.parse_args(_tiny(tmp_path / "run"))  # the canonical program: no compile
    config = load_config(args.config, args.overrides + [
        f"train.num_envs={args.num_envs}", f"train.total_env_steps={args.total_env_steps}"])
    calls = []

    def progress_fn(chunk, rows):
        calls.append((chunk, [dict(row) for row in rows], _rows(args.run_dir)))

    result = run_training(config, args.run_dir, progress=False, progress_fn=progress_fn)
    assert [chunk for chunk, _, _ in calls] == [1, 2, 3, 4]
    written = _rows(args.run_dir)
    for chunk, rows, csv_then in calls:
        assert len(rows) == 1 and csv_then == written[:chunk]
        assert {name: str(value) for name, value in rows[0].items()} == written[chunk - 1]
    assert result.last_row == calls[-1][1][0]
