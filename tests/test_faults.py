"""Faults during training: hard kills at random moments (during checkpoint writes too),
writes that fail (a full disk, a dir that cannot be written), corrupt and truncated
checkpoints, and checkpoints that would not fit on the disk."""

from __future__ import annotations

import errno
import os
import random
import shutil
import subprocess
import sys
import time
from types import SimpleNamespace

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
from tiny_runs import ROOT, copy_run, learning_columns, metrics_rows, shared_run, tiny_args

import train
from uavdef_jax.config import load_config
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training import runner
from uavdef_jax.training.metrics import MetricsLog
from uavdef_jax.training.program import make_trainer

TEMPORARY = f"*{ckpt.TEMPORARY_SUFFIX}*"
_tiny, _rows = tiny_args, metrics_rows


def _learning(run_dir):
    return learning_columns(metrics_rows(run_dir))


def _steps(run_dir, subdir=ckpt.CHECKPOINT_DIR):
    return sorted((p.name for p in (run_dir / subdir).iterdir() if p.name.isdigit()), key=int)


# Sets the file-size limit (RLIMIT_FSIZE; SIGXFSZ ignored, so that a write past it fails
# with EFBIG) and becomes `train.py`: no `preexec_fn`, which would fork a threaded process.
LIMITED = ("import os, resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
           "limit = int(sys.argv[1]); resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)); "
           "os.execv(sys.executable, [sys.executable, *sys.argv[2:]])")


def _train_process(args, limit_file_bytes=None, capture=True):
    """`train.py args` as a child process (its output captured, or dropped); with
    `limit_file_bytes`, no file it writes may grow beyond that (the write fails with
    EFBIG, as it fails with ENOSPC on a full disk)."""
    command, env = [str(ROOT / "train.py"), *args], dict(os.environ)
    if limit_file_bytes is not None:
        command = ["-c", LIMITED, str(limit_file_bytes), *command]
        # It reads the compilation cache but writes nothing there (entries would be cut short).
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1e9"
    output = subprocess.PIPE if capture else subprocess.DEVNULL
    return subprocess.Popen([sys.executable, *command], cwd=ROOT, env=env, stdout=output,
                            stderr=output, text=True)


@pytest.fixture(scope="module")
def finished_run():
    run_dir = shared_run("single")
    assert _steps(run_dir) == ["2", "4"]
    return run_dir


def _killed_after_chunk_2(finished_run, tmp_path):
    """A copy of `finished_run` as a kill after checkpoint 2 leaves it."""
    run_dir = copy_run(finished_run, tmp_path / "run")
    shutil.rmtree(run_dir / "checkpoints" / "4")
    return run_dir


def _kill_when(process, condition, timeout_s=300.0):
    """SIGKILL `process` as soon as `condition()` holds; False if it ended first."""
    deadline = time.monotonic() + timeout_s
    while process.poll() is None and time.monotonic() < deadline:
        if condition():
            process.kill()
            process.communicate()
            return True
        time.sleep(0.001)
    process.communicate()
    return False


def _progress(run_dir):
    rows = len(_rows(run_dir)) if (run_dir / "metrics.csv").exists() else 0
    checkpoints = _steps(run_dir) if (run_dir / ckpt.CHECKPOINT_DIR).is_dir() else []
    return f"{rows} metrics rows, checkpoints {checkpoints}"


def _writing(directory):
    return lambda: directory.is_dir() and any(directory.glob(TEMPORARY))


def _written(run_dir, since):
    """Metrics rows the run has written since time `since` (0 before its first write):
    whole lines past the header, since the child may be writing the file as it is read."""
    path = run_dir / "metrics.csv"
    if not path.exists() or path.stat().st_mtime <= since:
        return 0
    return max(path.read_text().count("\n") - 1, 0)


@pytest.mark.slow
def test_hard_kills_at_random_moments_resume_to_the_uninterrupted_metrics(tmp_path):
    """SIGKILL mid-best-policy, mid-checkpoint, at a random moment of start-up and at
    random moments of training (a random chunk, a random time into it: computing,
    evaluating or writing). Each restart resumes from the last complete checkpoint (or
    from the start) and the run ends with the metrics of the uninterrupted run."""
    args = dict(chunks=8, iterations_per_chunk=250, every=2)
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert train.main(_tiny(whole, **args)) == 0
    rng = random.Random(11)

    def during_start_up():
        when = time.monotonic() + rng.uniform(0.0, 6.0)
        return lambda: time.monotonic() >= when

    def during_training():
        latest = ckpt.latest_checkpoint(killed)
        target = (ckpt.read_meta(latest)["chunks"] if latest else 0) + rng.randint(1, 3)
        jitter, since, reached = rng.uniform(0.0, 0.6), time.time(), []  # 2-3 chunks

        def condition():
            if not reached and _written(killed, since) >= target:
                reached.append(time.monotonic())
            return bool(reached) and time.monotonic() >= reached[0] + jitter
        return condition

    attempts = [("best policy write", lambda: _writing(killed / ckpt.BEST_POLICY_DIR)),
                ("checkpoint write", lambda: _writing(killed / ckpt.CHECKPOINT_DIR)),
                ("start-up", during_start_up), ("training", during_training)]
    history = []
    for name, make_condition in attempts:
        resume = ["--resume"] if (killed / "config.yaml").exists() else []
        process = _train_process(_tiny(killed, **args) + resume, capture=False)
        was_killed = _kill_when(process, make_condition())
        history.append(f"{name}: killed={was_killed}, {_progress(killed)}")
        if name.endswith("write"):
            assert was_killed, f"the run ended before a {name} could be caught: {history}"
            directory = killed / (ckpt.CHECKPOINT_DIR if name.startswith("checkpoint")
                                  else ckpt.BEST_POLICY_DIR)
            assert any(directory.glob(TEMPORARY)), f"the kill missed the {name}: {history}"
    assert train.main(_tiny(killed, **args) + ["--resume"]) == 0, history
    assert _learning(killed) == _learning(whole), history
    assert _steps(killed) == _steps(whole) == ["6", "8"]
    assert _steps(killed, ckpt.BEST_POLICY_DIR) == _steps(whole, ckpt.BEST_POLICY_DIR)
    for directory in (killed / ckpt.CHECKPOINT_DIR, killed / ckpt.BEST_POLICY_DIR):
        assert not list(directory.glob(TEMPORARY)), "a killed save was left behind"


def test_a_checkpoint_write_that_fails_stops_the_run_and_keeps_the_last_checkpoint(
        finished_run, tmp_path):
    """Data files may not grow past 100 kB (RLIMIT_FSIZE), so checkpoint 4 fails midway
    through, as on a full disk: a clear message, checkpoint 2 intact, nothing left of
    checkpoint 4; once the disk has room, --resume ends where the whole run did."""
    run_dir = _killed_after_chunk_2(finished_run, tmp_path)
    process = _train_process(_tiny(run_dir) + ["--resume"], limit_file_bytes=100_000)
    _, stderr = process.communicate()
    assert process.returncode == 2, stderr
    message = next(line for line in stderr.splitlines() if line.startswith("train.py: error:"))
    assert message.startswith("train.py: error: cannot write checkpoint 4 to ")
    assert "File too large" in message
    assert f"the latest complete one, '{run_dir / 'checkpoints' / '2'}', is intact" in message
    assert "run again with --resume" in message
    assert _steps(run_dir) == ["2"] and not list((run_dir / "checkpoints").glob(TEMPORARY))
    assert ckpt.read_meta(ckpt.latest_checkpoint(run_dir))["chunks"] == 2
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert _learning(run_dir) == _learning(finished_run)


def test_a_metrics_write_that_fails_stops_the_run_and_resume_finishes_it(
        finished_run, tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    append = MetricsLog.append

    def disk_full_at_chunk_3(self, row):
        if row["chunk"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.path))
        append(self, row)

    monkeypatch.setattr(MetricsLog, "append", disk_full_at_chunk_3)
    assert train.main(_tiny(run_dir)) == 2
    err = capsys.readouterr().err
    assert f"cannot write '{run_dir / 'metrics.csv'}': No space left on device" in err
    assert f"'{run_dir / 'checkpoints' / '2'}', is intact" in err
    monkeypatch.setattr(MetricsLog, "append", append)
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    assert _learning(run_dir) == _learning(finished_run)


def test_a_run_dir_that_cannot_be_written_is_refused_before_training(tmp_path, capsys):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("a file, not a dir")
    assert train.main(_tiny(not_a_dir / "run")) == 2
    err = capsys.readouterr().err
    assert f"cannot write to run dir '{not_a_dir / 'run'}': Not a directory" in err
    assert "nothing was written" in err and not_a_dir.read_text() == "a file, not a dir"
    process = _train_process(_tiny(tmp_path / "full"), limit_file_bytes=0)
    _, stderr = process.communicate()
    assert process.returncode == 2
    assert f"cannot write '{tmp_path / 'full' / 'config.yaml'}': File too large" in stderr
    assert not (tmp_path / "full" / "config.yaml").exists()


def _pristine_state(run_dir):
    trainer = make_trainer(load_config(run_dir / "config.yaml"))
    template = jax.jit(trainer.init)(jax.random.key(0))
    return template, ckpt.restore_state(run_dir / "checkpoints" / "4", template)


def _same(a, b):
    a, b = (jax.tree.leaves(x.replace(key=jax.random.key_data(x.key))) for x in (a, b))
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


# After a restore that fails, orbax's asyncio callbacks find their event loop closed.
ORBAX_CLOSED_LOOP = "ignore:Exception ignored in:pytest.PytestUnraisableExceptionWarning"


@pytest.mark.filterwarnings(ORBAX_CLOSED_LOOP)
@pytest.mark.parametrize("damage", ["flip a byte", "truncate"])
def test_damaged_array_files_never_restore_silently(finished_run, tmp_path, damage):
    """Each data file of checkpoint 4's state, damaged in turn: the restore fails with an
    error naming the checkpoint, or (the bytes unused) gives back the very same arrays.

    Orbax alone restored some flipped bytes as wrong numbers without a word; the
    checksums saved in the meta catch those."""
    run_dir = copy_run(finished_run, tmp_path / "run")
    template, pristine = _pristine_state(run_dir)
    path = run_dir / "checkpoints" / "4"
    files = [f for f in (path / "state").rglob("*") if f.is_file() and "/d/" in f.as_posix()]
    assert len(files) >= 3
    failures = 0
    for file in files:
        original = file.read_bytes()
        damaged = bytearray(original)
        if damage == "truncate":
            damaged = damaged[:len(damaged) // 2]
        else:
            damaged[len(damaged) // 2] ^= 0x10
        file.write_bytes(bytes(damaged))
        try:
            restored = ckpt.restore_state(path, template)
        except ckpt.CheckpointError as error:
            failures += 1
            assert str(path) in str(error) and "'state'" in str(error)
            assert "checkpoint(s) ['2']" in str(error)  # where to fall back to instead
        else:
            assert _same(restored, pristine), f"{file} damaged, restored without an error"
        file.write_bytes(original)
    assert failures >= 1


@pytest.mark.filterwarnings(ORBAX_CLOSED_LOOP)
def test_arrays_that_differ_from_their_checksums_are_named(finished_run, tmp_path):
    """Checkpoint 4's state rewritten by orbax itself with one number changed (a change
    that orbax's own format cannot see): the restore names the array."""
    run_dir = copy_run(finished_run, tmp_path / "run")
    template, _ = _pristine_state(run_dir)
    state_dir = run_dir / "checkpoints" / "4" / "state"
    saved = ocp.StandardCheckpointer().restore(state_dir.absolute())
    layer = saved["agent"]["critic_params"]["params"]["Dense_1"]
    layer["bias"] = np.asarray(layer["bias"]).copy()
    layer["bias"][3] = np.nextafter(layer["bias"][3], np.float32(1))
    shutil.rmtree(state_dir)
    with ocp.StandardCheckpointer() as checkpointer:
        checkpointer.save(state_dir.absolute(), saved)
    with pytest.raises(ckpt.CheckpointError, match="is corrupt") as error:
        ckpt.restore_state(run_dir / "checkpoints" / "4", template)
    named = repr([".agent.critic_params['params']['Dense_1']['bias']"])
    assert f"the data of 'state' array(s) {named} do not match" in str(error.value)


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_or_truncated_meta_is_named(finished_run, tmp_path, capsys, damage):
    run_dir = copy_run(finished_run, tmp_path / "run")
    meta = run_dir / "checkpoints" / "4" / "meta" / "metadata"
    text = meta.read_text()
    meta.write_text("{not json" if damage == "garbage" else text[:len(text) // 2])
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert f"cannot read the metadata of checkpoint '{run_dir / 'checkpoints' / '4'}'" in err
    assert f"delete '{run_dir / 'checkpoints' / '4'}' to fall back to" in err
    if damage == "garbage":
        shutil.rmtree(run_dir / "checkpoints" / "4")
        assert train.main(_tiny(run_dir) + ["--resume"]) == 0
        assert _learning(run_dir) == _learning(finished_run)


def test_checksums_see_a_change_to_any_element_of_any_dtype():
    rng = np.random.default_rng(0)
    tree = {"f": rng.normal(size=(7, 3)).astype(np.float32), "i": np.arange(5, dtype=np.int32),
            "u": np.arange(4, dtype=np.uint32), "b": np.array([True, False, True]),
            "h": np.arange(6, dtype=np.float16), "z": np.zeros(3, np.float32)}
    reference = ckpt.tree_checksums(tree)
    assert set(reference) == {"['b']", "['f']", "['h']", "['i']", "['u']", "['z']"}
    for name, leaf in tree.items():
        for index in range(leaf.size):
            changed = leaf.copy().ravel()
            changed[index] = (not changed[index]) if leaf.dtype == bool else changed[index] + 1
            sums = ckpt.tree_checksums({**tree, name: changed.reshape(leaf.shape)})
            assert sums[f"['{name}']"] != reference[f"['{name}']"], (name, index)
            assert {k: v for k, v in sums.items() if k != f"['{name}']"} == {
                k: v for k, v in reference.items() if k != f"['{name}']"}
    swapped = tree["i"][[1, 0, 2, 3, 4]]
    assert ckpt.tree_checksums({**tree, "i": swapped})["['i']"] != reference["['i']"]
    negative_zero = np.array([-0.0, 0.0, 0.0], np.float32)
    assert ckpt.tree_checksums({**tree, "z": negative_zero})["['z']"] != reference["['z']"]


def test_host_and_device_checksums_agree():
    """Arrays spread over processes are summed under jit, the others by NumPy in blocks
    (here blocks of 7 words, so that the sums run over several)."""
    rng = np.random.default_rng(1)
    leaves = [rng.normal(size=(5, 9)).astype(np.float32), rng.integers(-9, 9, 40, np.int32),
              np.array([True, False] * 6), np.arange(13, dtype=np.float16), np.float32(3.5)]
    for leaf in leaves:
        device = tuple(int(x) for x in ckpt._device_checksum(jax.numpy.asarray(leaf)))
        assert ckpt._host_checksum(leaf) == device
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(ckpt, "CHECKSUM_BLOCK", 7)
            assert ckpt._host_checksum(leaf) == device


def test_the_kept_checkpoints_are_configurable_and_may_change_on_resume(tmp_path):
    run_dir = tmp_path / "keep"
    assert train.main(_tiny(run_dir, every=1, keep=3)) == 0
    assert _steps(run_dir) == ["2", "3", "4"]
    shutil.rmtree(run_dir / "checkpoints" / "4")
    assert train.main(_tiny(run_dir, every=1, keep=1) + ["--resume"]) == 0
    assert _steps(run_dir) == ["4"]
    assert load_config(run_dir / "config.yaml").train.keep_checkpoints == 1


def test_a_run_whose_checkpoints_do_not_fit_is_refused_with_what_it_needs(
        tmp_path, monkeypatch, capsys):
    free = 5_000_000
    monkeypatch.setattr(runner.shutil, "disk_usage", lambda path: SimpleNamespace(free=free))
    run_dir = tmp_path / "run"
    assert train.main(_tiny(run_dir, keep=3)) == 2
    err = capsys.readouterr().err
    config = load_config(shared_run("single") / "config.yaml")
    checkpoint = runner.format_bytes(runner.checkpoint_bytes(make_trainer(config))[0])
    assert "not enough disk for the run's checkpoints" in err
    assert f"1 run(s) x (3 kept + 1 being written) x {checkpoint}" in err
    assert "5.0 MB free on the disk of" in err and "lower train.keep_checkpoints" in err
    assert "nothing was written" in err and not run_dir.exists()
    assert train.main(_tiny(tmp_path / "seeds") + ["--seeds", "0", "1", "2"]) == 2
    assert "3 run(s) x (2 kept + 1 being written)" in capsys.readouterr().err
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(f"base: {ROOT / 'configs' / 'paper.yaml'}\nseeds: [0, 1]\n"
                     f"grid:\n  agent.gamma: [0.9, 0.95]\n")
    assert train.main(["--sweep", str(sweep), "--run-dir", str(tmp_path / "sw")]) == 2
    assert "4 run(s) x (2 kept + 1 being written)" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


def test_the_disk_bound_holds_for_a_real_checkpoint(finished_run):
    trainer = make_trainer(load_config(finished_run / "config.yaml"))
    checkpoint_bound, best_bound = runner.checkpoint_bytes(trainer)
    assert ckpt.disk_bytes(finished_run / "checkpoints" / "4") <= checkpoint_bound
    assert ckpt.disk_bytes(finished_run / "best_policy") <= best_bound
    plan = runner.disk_plan([runner.Member(trainer.config, finished_run)],
                            [(checkpoint_bound, best_bound)])
    assert plan.need_bytes == 3 * checkpoint_bound + 2 * best_bound
    assert plan.used_bytes == ckpt.disk_bytes(finished_run / "checkpoints") + ckpt.disk_bytes(
        finished_run / "best_policy")


@pytest.mark.parametrize(("meta", "named"), [
    ("[1, 2]", "is not a JSON object (it holds a list)"),
    ('"x"', "is not a JSON object (it holds a str)"),
    ('{"chunks": 4, "wall_time_s": "soon"}',
     "is incomplete: wall_time_s='soon' (expected int or float); best_greedy_success "
     "(missing); config (missing)"),
])
def test_checkpoint_meta_of_the_wrong_shape_is_named(finished_run, tmp_path, capsys, meta,
                                                     named):
    run_dir = copy_run(finished_run, tmp_path / "run")
    (run_dir / "checkpoints" / "4" / "meta" / "metadata").write_text(meta)
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert f"the metadata of checkpoint '{run_dir / 'checkpoints' / '4'}' {named}" in err
    assert f"delete '{run_dir / 'checkpoints' / '4'}' to fall back to" in err


def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_metrics_truncation_that_fails_is_named_and_changes_nothing(
        finished_run, tmp_path, capsys, monkeypatch):
    from uavdef_jax.training import metrics

    run_dir = _killed_after_chunk_2(finished_run, tmp_path)
    before = (run_dir / "metrics.csv").read_text()
    monkeypatch.setattr(metrics, "write_text_atomically", _disk_full)
    assert train.main(_tiny(run_dir) + ["--resume"]) == 2
    assert (f"train.py: error: cannot cut '{run_dir / 'metrics.csv'}' back to the 2 chunks of "
            f"its checkpoint: No space left on device (the file is as it was") in \
        capsys.readouterr().err
    assert (run_dir / "metrics.csv").read_text() == before


def _write_eval(path):
    from uavdef_jax.evaluation.report import write_json

    write_json(path, {"new": True})


def _write_config(path):
    from uavdef_jax.config import save_config

    save_config(load_config(ROOT / "configs" / "paper.yaml"), path)


def _write_sweep_summary(path):
    from uavdef_jax.experiments.sweep import Sweep, write_summary

    sweep = Sweep("s", (), (0,), 16, ())
    write_summary(path.parent, sweep, 0, [{"rank": 1, "variant": "a"}], None)


@pytest.mark.parametrize(("name", "write", "error"), [
    ("eval.json", _write_eval, "RunWriteError"),  # also sweep_eval.json, sweep.json
    ("config.yaml", _write_config, "OSError"),  # the runner names it (test above)
    ("summary.csv", _write_sweep_summary, "RunWriteError"),
])
def test_a_write_that_fails_midway_leaves_the_previous_file(tmp_path, monkeypatch, name, write,
                                                           error):
    """The rename that would replace the file fails (a kill or a full disk at that
    moment): the previous file is whole and no temporary file is left."""
    path = tmp_path / name
    path.write_text("the previous version\n")
    monkeypatch.setattr(os, "replace", _disk_full)
    with pytest.raises(OSError if error == "OSError" else runner.RunWriteError) as raised:
        write(path)
    if error == "RunWriteError":
        assert str(raised.value).startswith(f"cannot write '{path}': No space left on device")
    assert path.read_text() == "the previous version\n"
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_paths_the_os_refuses_are_named(tmp_path, capsys):
    """A name longer than the file system allows (ENAMETOOLONG from `Path.exists`)."""
    from uavdef_jax import rundir

    long = tmp_path / ("x" * 300)
    assert train.main(_tiny(long)) == 2
    assert f"train.py: error: cannot use the path '{long}': File name too long" in \
        capsys.readouterr().err
    checks = [lambda: rundir.prepare_run_dir(long, load_config(ROOT / "configs" / "paper.yaml"),
                                             resume=True),
              lambda: rundir.load_run_config(long), lambda: rundir.seed_dirs(long),
              lambda: rundir.is_policy_dir(long)]
    for check in checks:
        with pytest.raises(rundir.RunDirError, match=f"cannot use the path '.*{'x' * 300}"):
            check()


def test_metrics_and_config_are_fsynced_before_each_checkpoint(finished_run, tmp_path,
                                                               monkeypatch):
    """The resume after chunk 2 writes rows 3 and 4, then checkpoint 4: metrics.csv (with
    row 4) and config.yaml reach the disk before the checkpoint is begun."""
    run_dir = _killed_after_chunk_2(finished_run, tmp_path)
    events, fsync, save = [], os.fsync, ckpt.save_checkpoint

    def recorded_fsync(descriptor):
        path = os.readlink(f"/proc/self/fd/{descriptor}")
        if path == str(run_dir / "metrics.csv"):
            events.append(("fsync metrics.csv", len(_rows(run_dir))))
        elif path in (str(run_dir / "config.yaml"), str(run_dir)):
            events.append((f"fsync {os.path.basename(path)}", None))
        fsync(descriptor)

    def recorded_save(directory, chunk, *args, **kwargs):
        events.append(("checkpoint", chunk))
        save(directory, chunk, *args, **kwargs)

    monkeypatch.setattr(os, "fsync", recorded_fsync)
    monkeypatch.setattr(ckpt, "save_checkpoint", recorded_save)
    assert train.main(_tiny(run_dir) + ["--resume"]) == 0
    last = events.index(("checkpoint", 4))
    assert ("fsync metrics.csv", 4) in events[:last]
    assert ("fsync config.yaml", None) in events[:last]
    assert ("fsync run", None) in events[:last]
