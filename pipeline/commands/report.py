"""``ttpipe report OUT``: Table 2, Fig. 4 and a self-contained HTML report from a run."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output directory of `ttpipe run`")
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="do not print progress and output paths"
    )


def run(args: argparse.Namespace) -> int:
    from pipeline.report import write_report

    written = write_report(args.out, log=None if args.quiet else print)
    if not args.quiet:
        print(f"report: {written['report.html']}")
    return 0
