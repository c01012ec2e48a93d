"""The ``ttpipe`` command line: a thin dispatcher over :mod:`pipeline.commands`."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from pipeline import __version__
from pipeline.errors import TtpipeError

#: (command, module under pipeline.commands, one-line help), in the order ``--help`` lists.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "run", "process MCAP recordings into angle, phase and statistics tables"),
    ("report", "report", "write Table 2, Fig. 4 and an HTML report from a run's output"),
    ("query", "query", "run read-only SQL (DuckDB) over a run's output tables"),
    ("simulate", "simulate", "simulate a wheelchair-sprint cohort as MCAP files + ground truth"),
    ("ingest", "ingest", "convert C3D and SmartWheel files into a trial MCAP"),
    ("check", "check", "plausibility checks of recordings (load, landmarks, frames, qc)"),
    ("inspect", "inspect", "summarise an MCAP recording: topics, rates, occlusion, gaps"),
    ("view", "view", "write a trial as an MCAP for Foxglove: 3-D markers, frames, angles, phases"),
    ("config", "config", "print the effective configuration (TOML)"),
    ("cache", "cache", "cache housekeeping: stats and gc"),
    ("gimbal-lock-demo", "demo", "Experiment 1: rotation with the arm at the side (Fig. 3)"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ttpipe",
        description="Shoulder Tilt-and-Torsion and ISB Euler YXY angles from MCAP recordings "
        "of wheelchair propulsion.",
    )
    parser.add_argument("--version", action="version", version=f"ttpipe {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in COMMANDS:
        try:
            module = importlib.import_module(f"pipeline.commands.{module_name}")
        except ModuleNotFoundError as exc:  # command not part of this build
            if exc.name != f"pipeline.commands.{module_name}":
                raise
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


class _Terminated(BaseException):
    """SIGTERM (a scheduler stopping the job), raised in the main thread so that the run
    unwinds as on Ctrl-C: its workers are stopped with it, nothing half-written is left."""


def _terminate(signum: int, frame: object) -> None:
    raise _Terminated


def main(argv: Sequence[str] | None = None) -> int:
    import signal
    import threading

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args._run(args) or 0)
    except _Terminated:
        print("ttpipe: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except TtpipeError as exc:
        print(f"ttpipe {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ttpipe: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a path the command was given that cannot be used (a folder for a
        # file, under a regular file, no permission): what went wrong with which file, exit 2
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ttpipe {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
