"""Files written so that a kill or a full disk mid-write leaves the previous version.

Each write goes to a temporary file beside its target, is flushed and fsynced, and then
replaces the target with one `os.replace` (atomic on POSIX within one file system).
A failure removes the temporary file and re-raises the `OSError`, so the caller can
name the path in its own error.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_text_atomically(path: str | os.PathLike, text: str) -> None:
    """Replace `path` with `text` (UTF-8) in one step: the file holds either its old
    content or all of `text`, never a part of it."""
    target = Path(path)
    handle, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.",
                                         suffix=".partial")
    try:
        with os.fdopen(handle, "w", encoding="utf-8", newline="") as file:
            file.write(text)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_json_atomically(path: str | os.PathLike, data: Any) -> None:
    """`write_text_atomically` of `data` as indented JSON with a final newline."""
    write_text_atomically(path, json.dumps(data, indent=2) + "\n")


def fsync_file(path: str | os.PathLike) -> None:
    """Flush `path`'s data to the disk (what a power loss cannot take back)."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def check_output_file(path: str | os.PathLike, what: str) -> None:
    """Refuse, before any work, an output file that cannot be written: `path` is a dir,
    or one of its parents is a file. `what` names it in the error (e.g. ``--json``).

    Raises:
        ValueError: naming `what` and `path`.
        OSError: a path the OS refuses (e.g. a name too long).
    """
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{what} {str(target)!r} is a directory, not a file")
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{what} {str(target)!r}: {str(parent)!r} is a file")
            return
