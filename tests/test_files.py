"""Atomic writes: a failure mid-write leaves the previous version and no stray file."""

from __future__ import annotations

import json
import os

import pytest

from uavdef_jax import files


def test_an_atomic_write_replaces_the_file_whole(tmp_path):
    path = tmp_path / "eval.json"
    files.write_json_atomically(path, {"success_rate": 0.5})
    files.write_json_atomically(path, {"success_rate": 0.75})
    assert json.loads(path.read_text()) == {"success_rate": 0.75}
    assert [p.name for p in tmp_path.iterdir()] == ["eval.json"]


def test_a_failed_rename_keeps_the_previous_version(tmp_path, monkeypatch):
    path = tmp_path / "sweep_eval.json"
    files.write_json_atomically(path, {"kept": True})
    monkeypatch.setattr(os, "replace", _raise_disk_full)
    with pytest.raises(OSError, match="No space"):
        files.write_json_atomically(path, {"lost": True})
    assert json.loads(path.read_text()) == {"kept": True}
    assert [p.name for p in tmp_path.iterdir()] == ["sweep_eval.json"]


def test_a_failed_fsync_leaves_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "summary.csv"
    path.write_text("old\n")
    monkeypatch.setattr(os, "fsync", _raise_disk_full)
    with pytest.raises(OSError, match="No space"):
        files.write_text_atomically(path, "new\n")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.csv"]


def _raise_disk_full(*args):
    raise OSError(28, "No space left on device")
