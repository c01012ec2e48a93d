"""``ttpipe inspect FILE.mcap [--json]``: topics, rates, occlusion, gaps and metadata."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="the MCAP recording")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    import json

    from pipeline.io.inspect import format_report, inspect_file

    report = inspect_file(args.file)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2, sort_keys=True, allow_nan=False, default=str))
    else:
        print(format_report(report))
    return 0
