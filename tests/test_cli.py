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


def test_a_run_with_nothing_to_do_imports_no_heavy_library(tmp_path):
    # `ttpipe run` on an output that is up to date: configuration, keys, state, manifest.
    # None of it needs SciPy (scipy.signal alone took seconds to import), pandas, DuckDB or
    # matplotlib; the test names the ones that were imported anyway, and by whom
    import shutil

    from tests.conftest import FIXTURES, ROOT

    inputs = tmp_path / "in"
    shutil.copytree(FIXTURES / "sim", inputs, ignore=shutil.ignore_patterns("*.truth.parquet"))
    out = tmp_path / "out"
    assert main(["run", str(inputs), "--out", str(out), "-j", "1", "-q"]) == 0
    code = (
        "import sys\n"
        "from pipeline.cli import main\n"
        f"rc = main(['run', {str(inputs)!r}, '--out', {str(out)!r}, '-j', '1', '-q'])\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'pandas', 'duckdb', 'matplotlib'))\n"
        "print(rc, ' '.join(heavy[:5]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "4 unchanged" in proc.stderr
    assert proc.stdout.split() == ["0"], f"imported on a run with nothing to do: {proc.stdout}"
