"""Tests of relgraph_vision.commands: one module per subcommand, shared options, no CLI in the library."""

from __future__ import annotations

import argparse
import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from relgraph_vision import cli
from relgraph_vision.commands import UsageError, _options

PACKAGE = Path(__file__).resolve().parents[2] / "relgraph_vision"


def test_every_subcommand_has_its_module_in_commands():
    """cli.COMMANDS points each subcommand at a relgraph_vision.commands module defining both functions."""
    for name, (module_name, _) in cli.COMMANDS.items():
        assert module_name.startswith("relgraph_vision.commands.")
        module = importlib.import_module(module_name)
        function = name.replace("-", "_")  # train-pair -> configure_train_pair
        assert callable(getattr(module, f"configure_{function}"))
        assert callable(getattr(module, f"run_{function}"))


def test_usage_error_is_one_class_everywhere():
    """relgraph_vision.cli.UsageError stays importable and is the commands' ValueError."""
    assert cli.UsageError is UsageError is _options.UsageError
    assert issubclass(UsageError, ValueError)


def test_only_the_chosen_subcommand_is_imported():
    """Building the parser for one subcommand imports its module and no other command module."""
    code = (
        "import sys; from relgraph_vision.cli import build_parser; build_parser('synth'); "
        "print(sorted(m for m in sys.modules if m.startswith('relgraph_vision.commands.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "['relgraph_vision.commands._options', 'relgraph_vision.commands.synth']"


def _imports(path: Path) -> list[str]:
    """Every module an ``import`` in ``path`` names, in-function imports included."""
    names = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def test_library_modules_import_no_argparse_and_not_the_cli():
    """Outside cli.py and commands/, no relgraph_vision module imports argparse or the CLI."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE)
        if relative.parts[0] == "commands" or relative.name in ("cli.py", "__main__.py"):
            continue
        for name in _imports(path):
            if name == "argparse" or name.startswith(
                ("relgraph_vision.cli", "relgraph_vision.commands")
            ):
                offenders.append(f"{relative}: {name}")
    assert offenders == []


def test_shared_options_refuse_bad_values_naming_the_option():
    """Each shared check raises a UsageError whose message starts with its option."""
    bad = argparse.Namespace(
        model="/no/such/model.pt", score_threshold=1.5, seed=-1, min_success=2.0, target="sofa"
    )
    for check, option in (
        (_options.check_model, "--model"),
        (_options.check_score_threshold, "--score-threshold"),
        (_options.check_seed, "--seed"),
        (_options.check_min_success, "--min-success"),
        (_options.check_target, "--target"),
    ):
        with pytest.raises(UsageError, match=f"^{option} "):
            check(bad)
    good = argparse.Namespace(
        model=None, score_threshold=0.5, seed=0, min_success=None, target=None
    )
    for check in (
        _options.check_model,
        _options.check_score_threshold,
        _options.check_seed,
        _options.check_min_success,
        _options.check_target,
    ):
        check(good)
