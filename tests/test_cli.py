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


def test_unusable_paths_are_errors_naming_the_path(tmp_path, capsys):
    """A folder where a file is expected, a path under a regular file, a configuration that
    is not UTF-8: exit 2 and one line naming the path, never a traceback."""
    from pathlib import Path

    fixtures = Path(pipeline.__file__).resolve().parents[1] / "fixtures" / "sim"
    afile = tmp_path / "afile"
    afile.write_text("a file")
    latin = tmp_path / "latin.toml"
    latin.write_bytes("# caf\xe9\n".encode("latin-1"))
    trial = next(fixtures.rglob("*.mcap"))
    cases = [
        (["simulate", str(afile / "cohort"), "--participants", "1", "--sprints", "1"], str(afile)),
        (["run", str(trial), "--out", str(tmp_path / "o1"), "--cache-dir", str(afile / "c")], str(afile)),
        (["config", "--config", str(latin)], str(latin)),
        (["view", str(trial), "--out", str(afile)], str(afile)),
    ]
    for argv, named in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert named in err and "Traceback" not in err and err.count("\n") == 1, (argv, err)


def test_atomic_file_gives_up_when_the_folder_cannot_hold_files(tmp_path, monkeypatch):
    """The folder exists (mkdir succeeds) but creating a file in it still says ENOENT (as
    under /proc): an error, not a loop."""
    import os

    import pytest

    from pipeline.io import tables

    def no_entry(*args, **kwargs):
        raise FileNotFoundError(2, "No such file or directory", str(args[0]))

    monkeypatch.setattr(tables.os, "open", no_entry)
    with pytest.raises(FileNotFoundError), tables.atomic_file(tmp_path / "x.bin") as fh:
        fh.write(b"never")
    assert os.listdir(tmp_path) == []


def test_cache_commands_need_an_existing_output_folder(tmp_path, capsys):
    for sub in ("stats", "gc"):
        assert main(["cache", sub, str(tmp_path / "nosuch")]) == 2
        assert "no such output folder" in capsys.readouterr().err
    assert not (tmp_path / "nosuch").exists()


def test_sigterm_ends_a_run_like_an_interrupt(tmp_path, monkeypatch, capsys):
    """SIGTERM (a scheduler stopping the job) unwinds the run as Ctrl-C does: exit 143, a
    message, and the previous SIGTERM handler back afterwards."""
    import os
    import signal
    import time
    from pathlib import Path

    from pipeline import runner

    def stopped(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler raises before this ends
        raise AssertionError("SIGTERM did not stop the run")

    monkeypatch.setattr(runner, "run", stopped)
    before = signal.getsignal(signal.SIGTERM)
    fixtures = Path(pipeline.__file__).resolve().parents[1] / "fixtures"
    assert main(["run", str(fixtures), "--out", str(tmp_path / "out")]) == 143
    assert "terminated (SIGTERM)" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before
