"""``ttpipe cache stats|gc``: what the stage cache holds, and removing what nothing uses."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="cache_command", metavar="ACTION", required=True)
    st = sub.add_parser("stats", help="entries and size per stage")
    gc = sub.add_parser("gc", help="remove entries no current output depends on")
    for p in (st, gc):
        p.add_argument("out", metavar="OUT", help="output folder of a run")
        p.add_argument("--cache-dir", help="cache folder (default OUT/.cache)")
    gc.add_argument(
        "--keep-days", type=float, default=7.0,
        help="keep unused entries younger than this many days (default 7)",
    )


def run(args: argparse.Namespace) -> int:
    from pipeline.cache import Cache
    from pipeline.errors import ConfigError
    from pipeline.runner import RunState

    out = Path(args.out)
    if not out.is_dir():  # a typo must not report an empty cache, nor create OUT/.ttpipe
        raise ConfigError("OUT", f"{out}: no such output folder")
    cache = Cache(Path(args.cache_dir) if args.cache_dir else out / ".cache")
    if args.cache_command == "stats":
        stats = cache.stats()
        for stage in sorted(stats.entries):
            print(f"{stage:<12} {stats.entries[stage]:>7} entries {stats.bytes.get(stage, 0) / 1e6:>10.2f} MB")
        print(f"{'total':<12} {stats.total_entries:>7} entries {stats.total_bytes / 1e6:>10.2f} MB")
        return 0
    from pipeline.runner import output_lock

    # under the run lock: a run in progress may hold entries not yet in its state
    with output_lock(out, wait=True):
        state = RunState(out)
        live = {k for t in state.trials.values() for k in t.get("keys", {}).values()}
        removed = cache.gc(live, keep_days=args.keep_days)
    print(f"removed {removed} cache entries ({len(live)} live keys kept)")
    return 0
