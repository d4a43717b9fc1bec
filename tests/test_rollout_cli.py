"""The `python -m uavdef_jax.rollout` entry point."""

from __future__ import annotations

import json

import pytest

from uavdef_jax import rollout


def test_cli_prints_summary_and_writes_figure_and_json(tmp_path, capsys):
    figure, summary = tmp_path / "episode.png", tmp_path / "new" / "dir" / "summary.json"
    code = rollout.main(["--policy", "intercept", "--episodes", "16", "--plot", str(figure),
                         "--json", str(summary)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "pure_pursuit" in printed and "collision_course" in printed and "95% CI" in printed
    assert figure.stat().st_size > 10_000
    data = json.loads(summary.read_text())
    assert data["episodes"] == 16 and set(data["per_guidance"]) == {
        "pure_pursuit", "collision_course"}


def test_cli_applies_param_overrides(capsys):
    assert rollout.main(["--policy", "random", "--episodes", "16", "--set", "max_steps=5"]) == 0
    assert "timeout 16" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--episodes", "0"], ["--policy", "nope"],
                                  ["--num-uavs", "-3"]])
def test_cli_rejects_bad_arguments(argv):
    with pytest.raises(SystemExit) as exit_info:
        rollout.main(argv)
    assert exit_info.value.code == 2


def test_cli_reports_invalid_env_params(capsys):
    assert rollout.main(["--num-uavs", "80", "--episodes", "4"]) == 2
    assert "num_uavs" in capsys.readouterr().err
    assert rollout.main(["--set", "attack_radius=9", "--episodes", "4"]) == 2
    assert "attack_radius" in capsys.readouterr().err
    assert rollout.main(["--set", "num_uavs=3", "--episodes", "4"]) == 2
    assert "--num-uavs" in capsys.readouterr().err
    assert rollout.main(["--set", "observation_mode=egocentric", "--episodes", "4"]) == 2
    assert "paper" in capsys.readouterr().err
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        rollout.parse_overrides(["justaname"])
