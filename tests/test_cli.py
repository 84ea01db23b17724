"""Command-line conventions: --version, help text and defaults, program names, fast --help."""

import argparse
import json
import subprocess
import sys

import pytest

import uadt_drake
from uadt_drake import cli

SUBCOMMANDS = [name for name in cli.make_parser()._subparsers._group_actions[0].choices]


def _subparsers():
    return cli.make_parser()._subparsers._group_actions[0].choices


def test_help_imports_neither_pydrake_nor_numpy():
    """`--help` is answered from the standard library (imports on use), which is what makes
    it fast: `python3 -X importtime -m uadt_drake.cli --help` shows the rest."""
    code = ("import sys, json\nfrom uadt_drake.cli import main\n"
            "for argv in (['--help'], *[[c, '--help'] for c in sys.argv[1:]]):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('pydrake', 'numpy', 'scipy'))))")
    commands = [c for c in SUBCOMMANDS if c != "surgeon-bridge"]
    out = subprocess.run([sys.executable, "-c", code, *commands], capture_output=True, text=True, check=True).stdout
    assert json.loads(out.splitlines()[-1]) == []


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith(f"uadt-drake {uadt_drake.__version__}")


def test_every_option_has_help_and_says_its_default():
    for name, parser in _subparsers().items():
        if name == "surgeon-bridge":
            continue  # its own parser; checked below
        formatter = parser._get_formatter()
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"{name} {action.dest}: no help text"
            if action.option_strings and not isinstance(action, argparse._StoreTrueAction) and not action.required:
                assert "default" in formatter._get_help_string(action), f"{name} {action.option_strings}: no default"


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_each_command_names_itself(command, capsys):
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    out = capsys.readouterr().out
    assert out.startswith(f"usage: uadt-drake {command} "), out[:80]
    if command == "surgeon-bridge":
        assert out.count("(default:") >= 7  # every option


def test_faults_help_lists_every_row(capsys):
    from uadt_drake.validation.faults import FAULTS

    with pytest.raises(SystemExit):
        cli.main(["faults", "--help"])
    out = capsys.readouterr().out
    rows = out.split("rows:", 1)[1].splitlines()
    listed = {line.split()[0]: line.split(None, 1)[1] for line in rows if line.strip()}
    assert list(listed) == list(FAULTS)  # each with its description


def test_scenario_names_in_help_are_the_scenarios():
    from uadt_drake.config import scenario_names

    assert cli._scenario_names() == scenario_names()


def test_analysis_outputs_are_readable_by_others(tmp_path):
    """write_outputs stages in mkstemp files (0600); the outputs get the usual mode."""
    import os

    from uadt_drake.analysis.errors import write_outputs

    old = os.umask(0o022)
    try:
        paths = write_outputs({tmp_path / "a.csv": b"x\n", tmp_path / "sub" / "b.png": b"png"})
    finally:
        os.umask(old)
    assert [oct(p.stat().st_mode & 0o777) for p in paths] == ["0o644", "0o644"]


def test_diagram_out_folder(tmp_path, capsys):
    from uadt_drake.apps.diagram import DIAGRAMS_DIR, default_out_dir

    assert default_out_dir() == DIAGRAMS_DIR  # a checkout
    assert cli.main(["diagram", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "teleop.dot").read_text() == (DIAGRAMS_DIR / "teleop.dot").read_text()
    assert (tmp_path / "teleop.svg").stat().st_size > 10_000


def test_each_command_runs_in_its_own_module_of_apps():
    """cli.py only parses: every subcommand names its module in uadt_drake/apps/, which has
    a top-level ``main`` (read with ast, not imported: importing them takes seconds)."""
    import ast
    from pathlib import Path

    apps = Path(uadt_drake.__file__).resolve().parent / "apps"
    for name, parser in _subparsers().items():
        module = parser.get_default("app")
        assert module == name.replace("-", "_"), name
        tree = ast.parse((apps / f"{module}.py").read_text())
        assert any(isinstance(node, ast.FunctionDef) and node.name == "main" for node in tree.body), module
