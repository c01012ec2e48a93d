"""The ``ttpipe`` entry point: version, help, and error reporting."""

from __future__ import annotations

import subprocess
import sys

import pipeline
from pipeline.cli import COMMANDS, build_parser, main


def test_version_matches_package(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert capsys.readouterr().out.strip() == f"ttpipe {pipeline.__version__}"


def test_help_lists_every_available_command_with_its_line():
    import importlib.util

    text = " ".join(build_parser().format_help().split())  # argparse wraps long lines

    for name, module, help_text in COMMANDS:
        if importlib.util.find_spec(f"pipeline.commands.{module}") is not None:
            assert name in text and help_text in text


def test_console_script_runs_as_module():
    out = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert out.stdout.strip() == f"ttpipe {pipeline.__version__}"


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: ttpipe" in capsys.readouterr().out
