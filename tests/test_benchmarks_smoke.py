"""Smoke test of `python -m benchmarks.env --quick` (with or without jaxmarl installed)."""

from __future__ import annotations

import json
import sys

import pytest

from benchmarks import env as env_bench


def _run(tmp_path):
    out, markdown = tmp_path / "results" / "env.json", tmp_path / "BENCHMARKS.md"
    assert env_bench.main(["--quick", "--out", str(out), "--markdown", str(markdown)]) == 0
    return json.loads(out.read_text()), markdown.read_text()


def _by_impl(report):
    return {row["impl"]: row for row in report["measurements"]}


def test_quick_benchmark_writes_json_and_replaces_its_markdown_section(tmp_path, monkeypatch):
    (tmp_path / "BENCHMARKS.md").write_text("# Benchmarks\n\nIntro kept.\n")
    report, text = _run(tmp_path)

    assert {"cpu", "cores", "jax", "backend", "devices", "date"} <= set(report["machine"])
    rows = _by_impl(report)
    assert set(rows) == {"ours", "numpy", "simple_tag"}
    for impl in ("ours", "numpy"):
        row = rows[impl]
        assert (row["status"], row["num_envs"], row["num_uavs"]) == ("ok", 4, 5)
        assert row["agent_steps_per_s_best"] == pytest.approx(5 * row["env_steps_per_s_best"])
    assert rows["simple_tag"]["status"] in ("ok", "unavailable")
    [table_row] = report["table"]
    assert table_row["ours"] > 0 and table_row["ours_over_numpy"] > 0
    assert text.startswith("# Benchmarks\n\nIntro kept.\n")
    assert text.count(env_bench.MARKER_START) == text.count(env_bench.MARKER_END) == 1
    assert "| num_envs | num_uavs |" in text and "\n| 4 | 5 | " in text

    monkeypatch.setitem(sys.modules, "jaxmarl", None)  # the run without the bench extra
    report, rerun = _run(tmp_path)
    assert _by_impl(report)["simple_tag"]["status"] == "unavailable"
    assert report["table"][0]["ours_over_simple_tag"] is None
    assert rerun.count(env_bench.MARKER_START) == rerun.count(env_bench.MARKER_END) == 1
    assert rerun.startswith("# Benchmarks\n\nIntro kept.\n") and rerun.count("\n| 4 | 5 | ") == 1


def test_breakdown_writes_every_variant_and_its_own_section(tmp_path):
    from benchmarks import env_breakdown

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n\nKept.\n")
    out = tmp_path / "breakdown.json"
    argv = ["--num-envs", "4", "--steps", "3", "--repeats", "1", "--out", str(out),
            "--markdown", str(markdown)]
    assert env_breakdown.main(argv) == 0
    assert env_breakdown.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["variant"] for r in rows][0] == "env.step" and len(rows) == 5
    assert all(r["ms_per_step"] > 0 for r in rows)
    text = markdown.read_text()
    assert text.startswith("# Benchmarks\n\nKept.\n")
    assert text.count(env_breakdown.MARKERS[0]) == 1 and "| env.step |" in text
