"""The command line imports only the command it runs; ``--help`` still lists them all."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchctl import cli

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_a_named_command_imports_its_module_alone() -> None:
    out = _run(
        "import sys\n"
        "from benchctl.cli import main\n"
        "try:\n"
        "    main(['dry-run', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('benchctl.commands.')))\n"
        "print('scipy.signal' in sys.modules, 'matplotlib' in sys.modules, 'benchctl.report.html' in sys.modules)\n"
    )
    modules, heavy = out.strip().splitlines()[-2:]
    assert "benchctl.commands.dry_run" in modules
    assert "benchctl.commands.report" not in modules and "benchctl.commands.analyze" not in modules
    assert heavy == "False False False"


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(["--help"])
    assert stop.value.code == 0
    listed = capsys.readouterr().out
    for module in cli._load_commands():
        assert module.NAME in listed


@pytest.mark.parametrize("argv", [[], ["bogus"], ["-h", "dry-run"], ["dry_run"]])
def test_anything_else_gets_the_full_parser(argv: list[str]) -> None:
    assert cli._named_command(argv) is None


def test_the_named_command_parses_as_before() -> None:
    argv = ["dry-run", "plan.yaml", "--speed", "50", "--plain"]
    assert cli._named_command(argv) == "dry_run"
    assert vars(cli.build_parser("dry_run").parse_args(argv)) == vars(cli.build_parser().parse_args(argv))
