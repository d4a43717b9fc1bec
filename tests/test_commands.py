"""The console commands of pyproject.toml, and the line between commands and the library."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
COMMANDS = {target.partition(":")[0] for target in SCRIPTS.values()}


def test_every_console_script_resolves_to_a_main():
    assert set(SCRIPTS) == {"uavdef-train", "uavdef-evaluate", "uavdef-export", "uavdef-rollout",
                            "uavdef-sweep-eval", "uavdef-figures", "uavdef-scenarios",
                            "uavdef-leaderboard", "uavdef-learners"}
    for target in SCRIPTS.values():
        module, _, attribute = target.partition(":")
        assert attribute == "main"
        assert callable(getattr(importlib.import_module(module), attribute))


def test_every_command_is_named_as_its_console_script():
    from uavdef_jax.cli import NAMES

    assert set(NAMES) == COMMANDS
    for script, target in SCRIPTS.items():
        module = target.partition(":")[0]
        assert NAMES[module] == ("train.py" if module == "uavdef_jax.train" else script)


LONG = "x" * 300  # longer than a file name may be (255 bytes on ext4, tmpfs, overlayfs)


@pytest.mark.parametrize(("module", "argv"), [
    ("uavdef_jax.train", ["--run-dir", "{tmp}/run", "--set", "agent.gama=0.9"]),
    ("uavdef_jax.evaluate", ["--run-dir", "{tmp}/{long}"]),
    ("uavdef_jax.export", ["--run-dir", "{tmp}/{long}", "--out", "{tmp}/out"]),
    ("uavdef_jax.export", ["--run-dir", "{tmp}", "--out", "{tmp}/{long}/policy"]),
    ("uavdef_jax.rollout", ["--num-uavs", "80"]),
    ("uavdef_jax.experiments.sweep_eval", ["--run-dir", "{tmp}/{long}"]),
    ("uavdef_jax.experiments.figures", ["--sweep", "{tmp}", "--policy", "{tmp}",
                                        "--out", "{tmp}/{long}"]),
    ("uavdef_jax.experiments.scenarios", ["--seed", "-1"]),
    ("uavdef_jax.experiments.scenarios", ["--out", "{tmp}"]),
    ("uavdef_jax.experiments.scenarios", ["--json", "{tmp}/{long}.json"]),
    ("uavdef_jax.experiments.learners", ["--run", "A={tmp}/{long}", "--out", "{tmp}/out"]),
])
def test_bad_input_is_one_line_naming_the_command(tmp_path, capsys, module, argv):
    """Fails before anything is compiled: a config error, a bad size, or a path whose
    name the OS refuses (`OSError` ENAMETOOLONG from `exists()`), named in the line."""
    from uavdef_jax.cli import NAMES

    command = importlib.import_module(module)
    argv = [arg.format(tmp=tmp_path, long=LONG) for arg in argv]
    assert command.main(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{NAMES[module]}: error: "), lines
    if any(LONG in arg for arg in argv):
        assert "File name too long" in lines[0] and LONG in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_command_prints_its_help(capsys):
    from uavdef_jax import evaluate

    with pytest.raises(SystemExit) as exit_info:
        evaluate.main(["--help"])
    printed = capsys.readouterr().out
    assert exit_info.value.code == 0 and "--run-dir" in printed
    assert printed.startswith("usage: uavdef-evaluate ")


def test_the_root_train_py_is_the_packaged_command():
    import train
    from uavdef_jax import train as command

    assert train.main is command.main and train.parse_args is command.parse_args


def _imported_modules(path: Path) -> set[str]:
    modules = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
            modules.update(f"{node.module}.{alias.name}" for alias in node.names)
    return modules


def test_the_library_imports_no_command():
    library = [path for path in (ROOT / "uavdef_jax").rglob("*.py")
               if ".".join(path.relative_to(ROOT).with_suffix("").parts) not in COMMANDS]
    for path in library:
        assert not _imported_modules(path) & COMMANDS, f"{path} imports a command module"
