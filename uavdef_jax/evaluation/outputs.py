"""Where the evaluation commands may write: never into a run's own files.

Training alone writes a run dir's config.yaml, metrics.csv, `checkpoints/` and
`best_policy/`; an exported policy dir stays as exported. `check_output_dir` is the
rule of `evaluate` and `figures` (they add files of their own names to a dir);
`enclosing_run` and `runs_inside` are what `export` checks before it replaces a dir.
Paths the OS refuses (a name too long) raise its `OSError`, which names the path.
"""

from __future__ import annotations

import os
from pathlib import Path

from uavdef_jax.rundir import (
    BEST_POLICY_DIR,
    CHECKPOINT_DIR,
    CONFIG_FILE,
    METRICS_FILE,
    RunDirError,
    is_policy_dir,
)

RUN_FILES = (CONFIG_FILE, METRICS_FILE, CHECKPOINT_DIR, BEST_POLICY_DIR)
TRAINING_DIRS = (CHECKPOINT_DIR, BEST_POLICY_DIR)  # what only training writes in a run


def holds_run(path: Path) -> bool:
    """Whether dir `path` is a training run or a policy dir (or what is left of one):
    it holds one of `RUN_FILES`."""
    return any((path / name).exists() for name in RUN_FILES)


def enclosing_run(path: Path) -> Path | None:
    """The nearest parent of `path` (resolved) that `holds_run`, or None."""
    return next((parent for parent in path.resolve().parents if holds_run(parent)), None)


def runs_inside(path: Path) -> list[Path]:
    """The dirs strictly below `path` that `holds_run` (not looking inside them), sorted."""
    found = []
    for directory, subdirs, _ in os.walk(path):
        if Path(directory) != path and holds_run(Path(directory)):
            found.append(Path(directory))
            subdirs.clear()
    return sorted(found)


def check_output_dir(out_dir: Path, command: str) -> None:
    """Refuse an output dir of `command` (evaluate, figures) that would change a run or
    a policy dir: a file, a policy dir or a dir inside one, or a dir inside a run's
    `checkpoints/` or `best_policy/`.

    Raises RunDirError naming `out_dir` and what it would change.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirError(f"output dir {str(out_dir)!r} is a file; {command} writes its "
                          f"files into a dir: choose another --out")
    for directory in (out_dir.resolve(), *out_dir.resolve().parents):
        if is_policy_dir(directory):
            raise RunDirError(f"output dir {str(out_dir)!r} is inside the policy dir "
                              f"{str(directory)!r}, which stays as exported; choose another "
                              f"--out")
        if directory.name in TRAINING_DIRS and any(
                (directory.parent / name).exists() for name in (CONFIG_FILE, METRICS_FILE)):
            raise RunDirError(f"output dir {str(out_dir)!r} is inside {str(directory)!r}, "
                              f"which only training writes; choose another --out")
