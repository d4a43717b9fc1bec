"""Smoke test of `python -m benchmarks.env --quick` (with or without jaxmarl installed)."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

from benchmarks import env as env_bench

PAPER = str(Path(__file__).resolve().parents[1] / "configs" / "paper.yaml")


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


@pytest.mark.parametrize("module", ["flops", "train"])
def test_seeds_beyond_32_bits_are_refused(module, capsys):
    """2**32 would repeat seed 0's draws (JAX keeps a seed's low 32 bits)."""
    parse_args = importlib.import_module(f"benchmarks.{module}").parse_args
    assert parse_args(["--seed", str(2**32 - 1)]).seed == 2**32 - 1
    for seed in (2**32, -1):
        with pytest.raises(SystemExit) as exit_info:
            parse_args(["--seed", str(seed)])
        assert exit_info.value.code == 2
        assert "expected an integer in [0, 2**32)" in capsys.readouterr().err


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
    assert rows["simple_tag"]["status"] == "ok"  # jaxmarl comes with the dev extra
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
    assert seeds.main(["--config", PAPER, "--seeds", "2", "--num-envs", "4", "--iterations", "4",
                       "--repeats", "1",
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
    assert sweep.main(["--config", PAPER, "--sizes", "2", "--num-envs", "4", "--iterations", "2",
                       "--set", "replay.staging=false",  # the paper's staging halves the batch
                       "agent.actor_hidden=[16]", "agent.critic_hidden=[16]",
                       "replay.batch_size=16", "replay.capacity=1024",
                       "--out", str(out), "--markdown", str(markdown)]) == 0
    report = json.loads(out.read_text())
    assert [row["members"] for row in report["sizes"]] == [2]
    for row in report["sizes"]:
        assert row["one_program"]["run_s"] > 0 and row["one_by_one"]["run_s"] > 0
        assert row["speedup_with_compile"] > 0
    assert "## Sweeps in one program" in markdown.read_text()


# Small networks and buffer: the FLOP and scaling smoke runs compile in seconds. The smoke
# runs whose numbers do not depend on the recipe train the paper's simpler program (half
# the compile time of configs/default.yaml's: no twin critics, n-step window or delay).
TINY = ["agent.actor_hidden=[16]", "agent.critic_hidden=[16]", "replay.batch_size=16",
        "replay.capacity=1024"]


def test_ablations_benchmark_commands_and_the_times_it_adds_up(tmp_path, monkeypatch):
    """The commands it would run (the sweep, then each variant alone) and the sums it makes
    of their reported times, with a fake runner: no training (test_sweep.py checks that
    `train.py --sweep` prints the lines it reads)."""
    import yaml

    from benchmarks import ablations
    from uavdef_jax.config import load_config

    base = {"agent": {"critic_output": "linear"}, "replay": {"batch_size": 32},
            "train": {"num_envs": 8, "warmup_env_steps": 80}}
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base))
    sweep_file = tmp_path / "study.yaml"
    sweep_file.write_text(yaml.safe_dump({"base": "base.yaml", "seeds": [0], "variants": {
        "base": [], "tanh": ["agent.critic_output=tanh"]}}))
    commands = []

    def fake_run(command):  # what train.py prints, and a wall-clock, without training
        commands.append(command)
        if "--sweep" in command:
            return ("group 0: 2 members in one program, 30 s\n"
                    "group 1: 2 members in one program, 20 s\n"
                    "summary: 2 variants evaluated in 7 s\n"), 60.0
        return "", 40.0

    monkeypatch.setattr(ablations, "_run", fake_run)
    out, markdown = tmp_path / "ablations.json", tmp_path / "BENCHMARKS.md"
    argv = ["--sweep", str(sweep_file), "--seeds", "0", "1", "--set", "train.total_env_steps=800",
            "--work-dir", str(tmp_path / "work"), "--out", str(out), "--markdown", str(markdown)]
    assert ablations.main(argv) == 0
    sweep_command, *alone = commands
    assert sweep_command[sweep_command.index("--sweep") + 1] == str(sweep_file)
    assert "train.total_env_steps=800" in sweep_command and "--seeds" in sweep_command
    assert len(alone) == 2 and all(c[c.index("--seeds") + 1:][:2] == ["0", "1"] for c in alone)
    configs = [load_config(c[c.index("--config") + 1]) for c in alone]
    assert [c.agent.critic_output for c in configs] == ["linear", "tanh"]
    assert all(c.train.total_env_steps == 800 and c.train.num_envs == 8 for c in configs)
    report = json.loads(out.read_text())
    assert report["one_sweep"]["training_s"] == 53.0 and report["one_after_another_s"] == 80.0
    assert report["speedup"] == pytest.approx(80 / 53)
    assert report["config"]["groups"] == 2
    text = markdown.read_text()
    assert "| one sweep | 2 | 53 | 1.51x |" in text and "7 s more" in text
    with pytest.raises(SystemExit, match="already holds files"):  # nothing is deleted
        ablations.main(argv)
    assert len(list((tmp_path / "work" / "configs").iterdir())) == 2


def test_flops_benchmark_counts_by_hand_and_with_xla(tmp_path):
    from benchmarks import flops

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n\nKept.\n")
    out = tmp_path / "flops.json"
    # One kind of update (the actor steps and the targets refresh on every one): one compile.
    # Two devices: the FLOPs are the one-device program's, the time the sharded one's.
    assert flops.main(["--quick", "--devices", "2", "--set", *TINY,
                       "agent.policy_delay=1", "agent.target_update_period=1",
                       "--out", str(out), "--markdown", str(markdown)]) == 0
    report = json.loads(out.read_text())
    [row] = report["rows"]
    assert row["devices"] == 2
    # By hand: actor 73 -> 16 -> 2 (body-frame features), twin critics 75 -> 16 -> 1.
    actor, critics, critics_first = 2 * (73 * 16 + 16 * 2), 2 * 2 * (75 * 16 + 16), 4 * 75 * 16
    per_row = row["hand_flops_per_row"]
    assert per_row["act"] == actor
    assert per_row["critic_step"] == actor + 3 * critics + critics - critics_first
    assert per_row["actor_step"] == 3 * actor - 2 * 73 * 16 + 2 * critics
    hand = row["hand_flops_per_iteration"]
    updates = row["updates_per_iteration"]
    assert updates == 4  # 16 envs x 5 UAVs x replay ratio 0.8 / batch 16
    assert hand["act"] == 16 * 5 * actor
    assert hand["critic_steps"] == updates * 16 * per_row["critic_step"]
    assert hand["actor_steps"] == updates * 16 * per_row["actor_step"]
    assert hand["total"] == hand["act"] + hand["critic_steps"] + hand["actor_steps"]
    # XLA counts every op (the env's physics too), the loop bodies once: the iteration as
    # compiled holds one of its four updates.
    assert row["xla_flops_per_iteration"] > hand["total"]
    assert 0 < row["xla_iteration_as_compiled_fraction"] < 1
    assert row["s_per_iteration_best"] > 0 and row["matmul_flops_per_s"]["square"] > 0
    assert row["utilisation"]["hand_vs_representative"] == pytest.approx(
        hand["total"] / row["s_per_iteration_best"] / row["matmul_flops_per_s"]["representative"])
    text = markdown.read_text()
    assert text.startswith("# Benchmarks\n\nKept.\n") and "## FLOP utilisation" in text


def test_flops_update_kinds_follow_the_policy_delay_and_target_period():
    from benchmarks import flops
    from uavdef_jax.config import load_config

    config = load_config("configs/default.yaml")  # 64 updates per iteration, delay 2, period 10
    assert sum(flops.iteration_updates(config, config.warmup_iterations - 1).values()) == 0
    kinds = flops.iteration_updates(config, config.warmup_iterations)  # updates 0..63
    # the actor steps on even indices, the targets refresh after 9, 19, ..., 59 (all odd)
    assert kinds == {(True, False): 32, (False, False): 26, (False, True): 6}
    for kind in kinds:
        index = flops.representative_index(kind, config)
        assert (index % 2 == 0, (index + 1) % 10 == 0) == kind


def test_scaling_benchmark_measures_every_part(tmp_path):
    from benchmarks import scaling

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n")
    out = tmp_path / "scaling.json"
    assert scaling.main(["--quick", "--config", PAPER, "--num-uavs", "2", "--capacities", "1024",
                         "--set", *TINY,
                         "--out", str(out), "--markdown", str(markdown)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["num_uavs"] for r in rows["env"]] == [r["num_uavs"] for r in rows["compile"]] == [2]
    assert all(r["agent_steps_per_s_best"] > 0 and r["compile_s"] > 0 for r in rows["env"])
    assert all(r["compile_s"] > 0 and r["trace_s"] > 0 for r in rows["compile"])
    [rss] = rows["rss"]
    assert rss["capacity"] == 1024 and rss["peak_rss_mib"] > rss["rss_before_mib"] > 0
    assert rss["replay_mib"] >= 1024 * 72 * 4 / 2**20  # 72 float32 per transition at least
    assert "## Scaling with the swarm size" in markdown.read_text()


def test_figures_draw_every_report_and_note_the_missing_ones(tmp_path):
    import shutil
    from pathlib import Path

    from benchmarks import figures

    results = tmp_path / "results"
    results.mkdir()
    committed = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    for name in ("env.json", "train.json"):
        shutil.copy(committed / name, results / name)
    markdown = tmp_path / "BENCHMARKS.md"
    assert figures.main(["--results", str(results), "--out", str(results / "figures"),
                         "--markdown", str(markdown)]) == 0
    stems = {"env_vs_num_envs", "train_vs_num_envs", "updates_vs_num_envs"}
    assert {path.stem for path in (results / "figures").glob("*.png")} == stems
    text = markdown.read_text()
    assert "![env vs num envs](results/figures/env_vs_num_envs.png)" in text
    assert "scaling.json not found" in text and "sweep.json not found" in text
    assert "devices.json not found" in text


def test_devices_benchmark_times_each_device_count_and_draws_it(tmp_path):
    from benchmarks import devices, figures

    markdown = tmp_path / "BENCHMARKS.md"
    markdown.write_text("# Benchmarks\n")
    out = tmp_path / "devices.json"
    assert devices.main(["--quick", "--config", PAPER, "--out", str(out),
                         "--markdown", str(markdown)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["num_envs"], r["num_devices"]) for r in rows] == [(8, 1), (8, 2)]
    assert rows[0]["speedup_best"] == 1.0
    assert all(r["env_steps_per_s_best"] > 0 and r["updates_per_s_best"] > 0 for r in rows)
    assert "## Training throughput against devices" in markdown.read_text()
    assert figures.main(["--results", str(tmp_path), "--out", str(tmp_path / "figures"),
                         "--markdown", str(markdown)]) == 0
    assert (tmp_path / "figures" / "train_vs_devices.png").exists()


def test_devices_benchmark_refuses_more_devices_than_jax_sees(tmp_path, capsys):
    from benchmarks import devices

    assert devices.main(["--quick", "--devices", "1", "64", "--out", str(tmp_path / "d.json"),
                         "--markdown", str(tmp_path / "B.md")]) == 2
    assert "--devices 64 asks for more than the 2 device(s)" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()


def _gpu_script_commands() -> list[list[str]]:
    """The `run LIMIT MODULE ARGS...` lines of benchmarks/gpu.sh, as [MODULE, ARGS...]."""
    import shlex
    from pathlib import Path

    script = (Path(__file__).resolve().parents[1] / "benchmarks" / "gpu.sh").read_text()
    joined = script.replace("\\\n", " ").splitlines()
    return [shlex.split(line)[2:] for line in joined if line.startswith("run ")]


def test_gpu_script_parses_and_every_option_it_passes_exists():
    import importlib
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu.sh"
    subprocess.run(["bash", "-n", str(script)], check=True)
    commands = _gpu_script_commands()
    assert [command[0] for command in commands] == ["env", "train", "sweep", "flops"]
    for name, *args in commands:
        module = importlib.import_module(f"benchmarks.{name}")
        module.parse_args([*args, "--out", "x.json", "--markdown", "x.md"])  # exits if unknown
    assert "--num-envs 1024 4096 16384 65536" in " ".join(commands[0])
    from benchmarks import figures
    figures.parse_args(["--results", "r", "--out", "f", "--markdown", "m.md"])
    assert "nvidia-smi --query-gpu=name --format=csv" in script.read_text()
