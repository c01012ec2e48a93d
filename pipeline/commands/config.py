"""``ttpipe config``: print the effective configuration as documented TOML."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="TOML", help="configuration file to read (default: defaults)")
    parser.add_argument("--no-docs", action="store_true", help="omit the comment lines")


def run(args: argparse.Namespace) -> int:
    from pipeline.config import Config

    print(Config.load(args.config).to_toml(docs=not args.no_docs), end="")
    return 0
