"""What every command prints when it stops: one line `<command>: error: <message>`, exit 2.

A command's name is the one a user types: the console script of `[project.scripts]`
in pyproject.toml (`uavdef-evaluate`), and `train.py` for the trainer, which the
README runs as `python train.py` (its console script is `uavdef-train`). The same
name is argparse's `prog` (`parser`) for the commands other than `train.py`, so their
usage errors carry it too; `train.py` leaves argparse the name it was started by.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings
from collections.abc import Iterator

BAD_INPUT = 2  # the exit status of every command on bad input (argparse's too)

# module -> the name its messages carry
NAMES = {
    "uavdef_jax.train": "train.py",
    "uavdef_jax.evaluate": "uavdef-evaluate",
    "uavdef_jax.export": "uavdef-export",
    "uavdef_jax.rollout": "uavdef-rollout",
    "uavdef_jax.experiments.sweep_eval": "uavdef-sweep-eval",
    "uavdef_jax.experiments.figures": "uavdef-figures",
    "uavdef_jax.experiments.scenarios": "uavdef-scenarios",
    "uavdef_jax.experiments.leaderboard": "uavdef-leaderboard",
    "uavdef_jax.experiments.learners": "uavdef-learners",
}


def parser(module: str, doc: str) -> argparse.ArgumentParser:
    """The argument parser of command `module`: its name as `prog`, the first line of its
    module `doc` as the description."""
    return argparse.ArgumentParser(prog=NAMES[module], description=doc.splitlines()[0])


def describe(error: BaseException | str) -> str:
    """`error` as one line; an `OSError` names its path and the OS's reason
    (`cannot use the path '…': File name too long`)."""
    if isinstance(error, OSError) and error.filename is not None:
        text = f"cannot use the path {str(error.filename)!r}: {error.strerror or error}"
    else:
        text = str(error) or type(error).__name__
    return " ".join(text.split())


def report_error(module: str, error: BaseException | str) -> int:
    """Print `<command>: error: <message>` (one line) on stderr; return `BAD_INPUT` for
    `main` to return."""
    print(f"{NAMES[module]}: error: {describe(error)}", file=sys.stderr)
    return BAD_INPUT


@contextlib.contextmanager
def reporting_warnings(module: str, category: type[Warning]) -> Iterator[None]:
    """Print each `category` warning raised inside as one line `<command>: warning: …`
    on stderr; other warnings are shown as Python shows them."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", category)
        try:
            yield
        finally:
            for warning in caught:
                if issubclass(warning.category, category):
                    print(f"{NAMES[module]}: warning: {describe(str(warning.message))}",
                          file=sys.stderr)
                else:
                    warnings.showwarning(warning.message, warning.category, warning.filename,
                                         warning.lineno)
