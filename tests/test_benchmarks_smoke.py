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


def test_prng_impl_option_names_the_impl_and_rejects_unknown_ones(capsys):
    assert env_bench.parse_args(["--quick"]).prng_impl == "threefry2x32"
    assert env_bench.parse_args(["--quick", "--prng-impl", "rbg"]).prng_impl == "rbg"
    with pytest.raises(SystemExit):
        env_bench.parse_args(["--quick", "--prng-impl", "no_such_impl"])
    assert "--prng-impl" in capsys.readouterr().err


def test_ours_runs_with_rbg_keys():
    row = env_bench.bench_ours(num_envs=4, num_uavs=5, steps=3, repeats=1, prng_impl="rbg")
    assert row["status"] == "ok" and row["agent_steps_per_s_best"] > 0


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
    assert report["config"]["prng_impl"] == "threefry2x32" and "`threefry2x32` PRNG" in text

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


def test_train_benchmark_times_both_modes_and_writes_its_section(tmp_path):
    from pathlib import Path

    from benchmarks import train as train_bench

    config = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n\nKept.\n")
    out = tmp_path / "train.json"
    argv = ["--num-envs", "4", "--iterations", "2", "--repeats", "1", "--out", str(out),
            "--markdown", str(markdown), "--config", str(config), "--set",
            "train.num_envs=4", "replay.capacity=16", "replay.batch_size=8",
            "agent.actor_hidden=[8]", "agent.critic_hidden=[8]",
            "train.replay_ratio=0.4"]  # 4 envs x 5 UAVs x 0.4 / 8: one update per iteration
    assert train_bench.main(argv) == 0
    [row] = json.loads(out.read_text())["rows"]
    assert (row["num_envs"], row["capacity"], row["warmup_iterations"]) == (4, 16, 1)
    for mode in ("fused", "unfused"):
        entry = row[mode]
        assert entry["compile_s"] > 0 and len(entry["times_s"]) == 1
        assert entry["agent_steps_per_s_best"] == pytest.approx(5 * entry["env_steps_per_s_best"])
        assert entry["updates_per_s_best"] == pytest.approx(entry["env_steps_per_s_best"] / 4)
    assert row["ratio_best"] > 0 and set(row["piece_ms"]) == {"split", "collect", "store", "learn"}
    assert row["max_abs_actor_param_diff"] < 1e-5  # the loop computes what the program does
    text = markdown.read_text()
    assert text.startswith("# Benchmarks\n\nKept.\n")
    assert text.count(train_bench.MARKERS[0]) == 1 and "\n| 4 | " in text


def test_replay_benchmark_writes_json_and_its_own_section(tmp_path):
    from benchmarks import replay as replay_bench

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n\nKept.\n")
    out = tmp_path / "replay.json"
    argv = ["--capacity-log2", "8", "--add-batch-size", "48", "--sample-batch-size", "8",
            "--update-size", "8", "--repeats", "2", "--loop-steps", "2", "--out", str(out),
            "--markdown", str(markdown)]
    assert replay_bench.main(argv) == 0
    report = json.loads(out.read_text())
    assert {"cpu", "cores", "jax", "date"} <= set(report["machine"])
    ops = {row["op"]: row for row in report["table"]}
    assert list(ops) == [*replay_bench.OPS, "dispatch"]
    assert all(ops[op]["ours_call_us"] > 0 and ops[op]["ours_loop_us"] > 0
               for op in replay_bench.OPS)
    text = markdown.read_text()
    assert text.startswith("# Benchmarks\n\nKept.\n") and "| add 48 |" in text

    # Without the bench extra: flashbax's columns are dashes and the reason is noted.
    report["measurements"] = [r for r in report["measurements"] if r["impl"] == "ours"]
    report["unavailable"] = {"flashbax": "flashbax not importable"}
    report["table"] = replay_bench.comparison_rows(report["measurements"])
    assert all(row["flashbax_call_us"] is None for row in report["table"])
    env_bench.update_markdown(markdown, replay_bench.markdown_section(report),
                              replay_bench.MARKERS)
    rerun = markdown.read_text()
    assert rerun.count(replay_bench.MARKERS[0]) == rerun.count(replay_bench.MARKERS[1]) == 1
    assert rerun.startswith("# Benchmarks\n\nKept.\n") and "flashbax not importable" in rerun


def test_seeds_benchmark_times_both_index_variants_and_they_agree(tmp_path):
    from benchmarks import seeds

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n")
    out = tmp_path / "seeds.json"
    assert seeds.main(["--seeds", "2", "--num-envs", "4", "--iterations", "4", "--repeats", "1",
                       "--set", "agent.actor_hidden=[16]", "agent.critic_hidden=[16]",
                       "replay.batch_size=16", "replay.capacity=1024",
                       "--out", str(out), "--markdown", str(markdown)]) == 0
    report = json.loads(out.read_text())
    assert set(report["variants"]) == {"shared index", "per-seed index"}
    assert report["config"]["updates_per_iteration"] >= 1
    assert report["max_abs_actor_param_diff"] < 1e-4 and report["speedup_best"] > 0
    assert "## Seeds in one program" in markdown.read_text()


def test_sweep_benchmark_times_one_program_against_runs_one_by_one(tmp_path):
    from benchmarks import sweep

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n")
    out = tmp_path / "sweep.json"
    assert sweep.main(["--sizes", "2", "--num-envs", "4", "--iterations", "2",
                       "--set", "agent.actor_hidden=[16]", "agent.critic_hidden=[16]",
                       "replay.batch_size=16", "replay.capacity=1024",
                       "--out", str(out), "--markdown", str(markdown)]) == 0
    report = json.loads(out.read_text())
    assert [row["members"] for row in report["sizes"]] == [2]
    for row in report["sizes"]:
        assert row["one_program"]["run_s"] > 0 and row["one_by_one"]["run_s"] > 0
        assert row["speedup_with_compile"] > 0
    assert "## Sweeps in one program" in markdown.read_text()
