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
                            "uavdef-sweep-eval", "uavdef-figures"}
    for target in SCRIPTS.values():
        module, _, attribute = target.partition(":")
        assert attribute == "main"
        assert callable(getattr(importlib.import_module(module), attribute))


def test_a_command_prints_its_help(capsys):
    from uavdef_jax import evaluate

    with pytest.raises(SystemExit) as exit_info:
        evaluate.main(["--help"])
    assert exit_info.value.code == 0 and "--run-dir" in capsys.readouterr().out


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
