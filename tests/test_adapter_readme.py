"""The README's adapter examples run as written (so that they cannot rot)."""

from __future__ import annotations

import re
from pathlib import Path

import jaxmarl.environments  # noqa: F401 (see below)
import numpy as np
import pytest

# Importing JaxMARL sets sys.stdout back to sys.__stdout__ (jaxmarl.environments.mabrax),
# which would bypass capsys if it first happened inside the JaxMARL example.

README = Path(__file__).resolve().parents[1] / "README.md"
SECTION = "## Adapters: JaxMARL, gymnax, PettingZoo"
MAX_LINES = 12


def adapter_examples() -> list[str]:
    """The python code blocks of the README's adapter section, in order."""
    text = README.read_text()
    assert SECTION in text, f"README has no section {SECTION!r}"
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)


def test_there_is_one_short_example_per_adapter():
    examples = adapter_examples()
    imports = ["from uavdef_jax.adapters import JaxMARLEnv",
               "from uavdef_jax.adapters.gymnax import GymnaxEnv",
               "from uavdef_jax.adapters.pettingzoo import UAVDefenseParallelEnv"]
    assert len(examples) == len(imports)
    for example, line in zip(examples, imports, strict=True):
        assert line in example and len(example.strip().splitlines()) <= MAX_LINES
    assert "uavdef_jax/adapters/" in README.read_text().split("## Layout", 1)[1]


def printed_as_commented(example: str) -> list[str]:
    """What each top-level `print(...)  # comment` line says it prints: its comment up
    to the first colon."""
    return [line.split("# ", 1)[1].split(":")[0].strip() for line in example.splitlines()
            if line.startswith("print(")]


@pytest.mark.parametrize("index", range(3), ids=["jaxmarl", "gymnax", "pettingzoo"])
def test_readme_adapter_example_runs_and_prints_what_it_says(index, capsys):
    example = adapter_examples()[index]
    namespace: dict = {}
    exec(compile(example, f"README adapter example {index}", "exec"), namespace)
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed == printed_as_commented(example)
    if index == 0:
        assert sorted(namespace["obs"]) == [f"uav_{i}" for i in range(5)]
    elif index == 1:
        np.testing.assert_allclose(namespace["reward"],
                                   namespace["info"]["uav_rewards"].mean(axis=1), rtol=1e-6)
    else:
        assert namespace["env"].agents == []
