"""The leaderboard: methods run once and kept, the learner resumed, the tables and figure."""

from __future__ import annotations

import json

import pytest
from tiny_runs import ROOT, canonical_overrides, copy_run, shared_run

from uavdef_jax.config import load_config
from uavdef_jax.experiments import leaderboard
from uavdef_jax.scenarios import SCENARIOS

SCENARIO = "paper-5uav-v1"  # the env of the canonical tiny run (configs/paper.yaml)


def test_the_learner_trains_the_default_config_on_each_scenario_with_its_budget():
    hard = leaderboard.learner_config("hard-3uav-v1")
    default = load_config(ROOT / "configs/default.yaml")
    assert (hard.env.scenario, hard.env.num_uavs) == ("hard-3uav-v1", 3)
    assert hard.agent == default.agent and hard.replay == default.replay
    assert dict(hard.env.params) == dict(default.env.params)
    assert hard.train.total_env_steps == leaderboard.DEFAULT_BUDGET[0]
    assert load_config(ROOT / "configs/hard.yaml") == hard  # the learner of its scenario
    big = leaderboard.learner_config("sparse-kill-30uav-v1")
    assert (big.train.total_env_steps, big.train.num_envs) == \
        leaderboard.LEARNER_BUDGETS["sparse-kill-30uav-v1"]
    assert set(leaderboard.LEARNER_BUDGETS) <= set(SCENARIOS)
    for method, critic_input in (("ippo", "own"), ("mappo", "team")):
        ppo = leaderboard.learner_config("hard-3uav-v1", method)
        assert (ppo.agent.kind, ppo.agent.critic_input) == ("ppo", critic_input)
        assert ppo.train.total_env_steps == hard.train.total_env_steps  # one budget
        assert (ppo.env.scenario, ppo.env.num_uavs) == ("hard-3uav-v1", 3)


@pytest.mark.parametrize("rates, improving", [
    ([0.1, 0.5, 0.80, 0.80, 0.80, 0.80, 0.80, 0.81], False),  # flat: within 2 SE of 4096
    ([0.1, 0.3, 0.50, 0.60, 0.65, 0.70, 0.75, 0.85], True),   # the last quarter is best
    ([0.1, 0.9, 0.85, 0.80, 0.80, 0.80, 0.80, 0.80], False),  # peaked early
])
def test_a_learner_still_improving_at_its_end_is_flagged(rates, improving):
    curve = [(1000 * i, rate) for i, rate in enumerate(rates)]
    verdict = leaderboard.still_improving(curve, episodes=4096)
    assert verdict["improving"] is improving
    assert verdict["best_in_last_quarter"] == max(rates[6:])
    assert leaderboard.still_improving(curve[:3], 4096)["improving"] is None


def _board_args(tmp_path, *extra):
    return ["--scenarios", SCENARIO, "--episodes", "16", "--no-progress",
            "--run-root", str(tmp_path / "runs"), "--out", str(tmp_path / "board.md"),
            "--json", str(tmp_path / "board.json"), "--figure", str(tmp_path / "board.png"),
            *extra]


def test_methods_run_once_are_kept_and_the_board_is_written(tmp_path, monkeypatch, capsys):
    canonical = load_config(ROOT / "configs/paper.yaml",
                            [*canonical_overrides(), "train.total_env_steps=800"])
    # Every learner method trains the canonical run; each finds its own run dir finished.
    monkeypatch.setattr(leaderboard, "learner_config", lambda scenario, method: canonical)
    monkeypatch.setattr(leaderboard, "generalist_config", lambda: canonical)
    monkeypatch.setattr(leaderboard, "generalist_scenarios", lambda config: [SCENARIO])
    copy_run(shared_run("seeds"), tmp_path / "runs" / SCENARIO)
    copy_run(shared_run("seeds"), tmp_path / "runs" / "ippo" / SCENARIO)
    copy_run(shared_run("seeds"), tmp_path / "runs" / "generalist")
    args = _board_args(tmp_path, "--methods", "intercept", "planner", "learner", "ippo",
                       "generalist", "--seeds", "0", "1", "--planner-episodes", "4")
    assert leaderboard.main(args) == 0
    out = capsys.readouterr().out
    assert f"{SCENARIO}: learner ..." in out and f"{SCENARIO}: ippo ..." in out
    board = json.loads((tmp_path / "board.json").read_text())
    row = board["scenarios"][SCENARIO]
    assert set(row) == {"intercept", "planner", "learner", "ippo", "generalist"}
    assert row["generalist"]["run_dir"] == str(tmp_path / "runs" / "generalist")
    assert row["generalist"]["config"] == "configs/generalist.yaml"
    assert row["generalist"]["per_seed"] == row["learner"]["per_seed"]  # the same run here
    assert row["ippo"]["run_dir"] == str(tmp_path / "runs" / "ippo" / SCENARIO)
    assert row["ippo"]["config"] == "configs/ppo.yaml"
    assert row["planner"]["privileged"] and row["planner"]["summary"]["episodes"] == 4
    assert row["planner"]["compute"]["env_steps_per_decision"] > 0
    learner = row["learner"]
    assert set(learner["per_seed"]) == {"0", "1"} and learner["summary"]["episodes"] == 32
    assert learner["budget"] == {"total_env_steps": 800, "num_envs": 8}
    assert set(learner["still_improving"]) == {"0", "1"}
    assert row["intercept"]["summary"]["episodes"] == 16
    aggregates = board["summary"]["aggregates"]
    assert set(aggregates) == {"intercept", "planner", "learner", "ippo", "generalist"}
    assert set(board["summary"]["probability_of_improvement"]) == {
        "learner > intercept", "learner > planner", "ippo > intercept", "ippo > planner",
        "ippo > learner", "generalist > intercept", "generalist > planner",
        "generalist > learner"}
    assert board["summary"]["partial"] == {}
    iqm = aggregates["learner"]["iqm"]
    assert iqm["low"] <= iqm["point"] <= iqm["high"]
    text = (tmp_path / "board.md").read_text()
    assert f"| `{SCENARIO}` |" in text and "not run" in text and "planner (privileged)" in text
    assert "| IPPO |" in text and "| MAPPO |" in text
    assert "generalist - specialist (points)" in text and text.count(" | +0.0 |") == 1
    assert "ms per decision" in text
    assert (tmp_path / "board.png").stat().st_size > 10_000
    # A second call finds everything done; other settings run the method again.
    assert leaderboard.main(args) == 0
    assert "..." not in capsys.readouterr().out
    assert json.loads((tmp_path / "board.json").read_text())["scenarios"] == board["scenarios"]
    assert leaderboard.main(_board_args(tmp_path, "--methods", "intercept",
                                        "--episodes", "24")) == 0
    assert f"{SCENARIO}: intercept ..." in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    (["--scenarios", "nope"], "unknown scenario(s) ['nope']"),
    (["--seeds", "0", "0"], "seeds"),
    (["--json", "{tmp}"], "is a directory"),
])
def test_bad_input_is_refused_before_any_work(tmp_path, capsys, extra, message):
    extra = [arg.format(tmp=tmp_path) for arg in extra]
    assert leaderboard.main(_board_args(tmp_path) + extra) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "board.md").exists()


def _result(kind: str, rate: float, per_seed: dict[str, float] | None = None) -> dict:
    summary = {"success_rate": rate, "success_ci95": [rate - 0.01, rate + 0.01]}
    if per_seed is None:
        return {"kind": kind, "summary": summary}
    return {"kind": kind, "summary": summary, "mean_success": rate,
            "per_seed": {s: {"success_rate": r} for s, r in per_seed.items()},
            "seed_min": min(per_seed.values()), "seed_max": max(per_seed.values())}


def test_aggregates_cover_the_scenarios_of_the_complete_methods_and_each_partial_one():
    board = {"scenarios": {
        "hard-3uav-v1": {"intercept": _result("heuristic", 0.74),
                         "learner": _result("learner", 0.875, {"0": 0.87, "1": 0.88}),
                         "ippo": _result("learner", 0.70, {"0": 0.69, "1": 0.71})},
        "lone-1uav-v1": {"intercept": _result("heuristic", 0.26),
                         "learner": _result("learner", 0.36, {"0": 0.36, "1": 0.36})},
    }}
    summary = leaderboard.summarize_board(board)
    assert summary["scenarios_aggregated"] == ["hard-3uav-v1", "lone-1uav-v1"]
    assert set(summary["aggregates"]) == {"intercept", "learner"}
    assert summary["aggregates"]["learner"]["runs"] == 2
    assert summary["aggregates"]["learner"]["mean"]["point"] == pytest.approx(0.6175)
    assert summary["aggregates"]["intercept"]["mean"]["point"] == pytest.approx(0.50)
    # Both seeds beat intercept on both scenarios: P(learner > intercept) = 1.
    assert summary["probability_of_improvement"]["learner > intercept"]["point"] == 1.0
    # IPPO, on one scenario so far, is summarised beside the others on that one.
    ippo = summary["partial"]["ippo"]
    assert ippo["scenarios_aggregated"] == ["hard-3uav-v1"]
    assert ippo["aggregates"]["learner"]["mean"]["point"] == pytest.approx(0.875)
    assert ippo["aggregates"]["ippo"]["mean"]["point"] == pytest.approx(0.70)
    assert ippo["probability_of_improvement"]["ippo > learner"]["point"] == 0.0
    assert ippo["probability_of_improvement"]["ippo > intercept"]["point"] == 0.0
    text = "\n".join(leaderboard._aggregate_lines({"summary": summary}))
    assert "### IPPO on the 1 scenarios it has finished so far" in text
    assert "P(ippo > learner) = 0.00" in text


def test_the_generalist_plays_the_scenarios_it_draws_from():
    config = leaderboard.generalist_config()
    assert leaderboard.generalist_scenarios(config) == [
        s for s in SCENARIOS if s != "sparse-kill-30uav-v1"]  # 1 neighbour: another observation
    assert config.agent == load_config(ROOT / "configs/default.yaml").agent
