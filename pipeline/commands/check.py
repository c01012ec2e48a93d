"""``ttpipe check``: the plausibility checks of recordings, right after ingest.

    ttpipe check FILE.mcap... [--mapping MAPPING.toml] [--config CONFIG.toml] [--brief]

Runs load, landmarks, frames and qc only (no sync, phases or tables; fast) on each recording
(files, or folders searched recursively for ``*.mcap``) and prints a table of the checks per
trial. A stage that cannot run (e.g. a mapping without the landmarks the trunk needs) is
printed as a note and the checks that need it are ``skip``; qc runs on what exists. Exit code
1 if a check fails or a file cannot be read, 0 otherwise, 2 on a usage error.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from pipeline.errors import TtpipeError

__all__ = ["add_arguments", "check_trial", "format_qc", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="FILE.mcap",
                        help="trial MCAP files or folders (searched recursively)")
    parser.add_argument("--mapping", metavar="TOML", help="marker mapping overriding each file's")
    parser.add_argument("--config", metavar="TOML", help="configuration file (see `ttpipe config`)")
    parser.add_argument("--brief", action="store_true", help="list only the checks that do not pass")


def _why(exc: TtpipeError) -> str:
    """An error without its file prefix (the table already names the file)."""
    problem = getattr(exc, "problem", None)
    if problem is None:
        return str(exc)
    channel = getattr(exc, "channel", None)
    return f"{channel}: {problem}" if channel else str(problem)


def check_trial(trial: Any, config: Any = None) -> tuple[Any, dict[str, str]]:
    """Landmarks, frames and qc of one loaded trial, as ``ttpipe check`` runs them.

    Returns the :class:`~pipeline.stages.qc.Qc` result and, by stage name, the error of any
    stage that could not run (its checks are ``skip`` rows giving the reason).
    """
    from pipeline.config import Config
    from pipeline.mapping import MarkerMapping
    from pipeline.stages import frames, landmarks, qc

    config = config or Config.load()
    mapping = MarkerMapping.from_dict(trial.info.mapping, trial.source)
    why: dict[str, str] = {}
    lm = fr = None
    try:
        lm = landmarks.run(trial, mapping, config.params("landmarks"))
    except TtpipeError as exc:
        why["landmarks"] = f"the landmarks stage cannot run ({_why(exc)})"
    if lm is not None:
        try:
            fr = frames.run(lm, mapping.trunk, trial.info.inter_acromial_distance_m,
                            config.params("frames"))
        except TtpipeError as exc:
            why["frames"] = f"the frames stage cannot run ({_why(exc)})"
    why.setdefault("sync", "not run by ttpipe check (ttpipe run checks it)")
    why.setdefault("phases", "not run by ttpipe check (ttpipe run checks it)")
    return qc.run(trial, mapping, lm, fr, config.params("qc"), why=why), why


def _number(value: float, unit: str) -> str:
    if value is None or not math.isfinite(value):
        return ""
    if unit == "m":
        return f"{value * 100:.1f} cm" if abs(value) < 1 else f"{value:.3g} m"
    return f"{value:.3g}" + (f" {unit}" if unit not in ("", "-") else "")


def format_qc(result: Any, info: Any = None, brief: bool = False) -> list[str]:
    """The printed table of one trial: a header line, one line per check (``--brief``: only
    those not passing), each suggestion on the line below its check."""
    st = result.status()
    counts = {s: sum(r.status == s for r in result.rows) for s in ("pass", "warn", "fail", "skip")}
    who = ""
    if info is not None:
        who = (f"{info.participant} session {info.session} trial {info.trial} sprint "
               f"{info.sprint} ({info.side}): ")
    rejected = int((~result.qc_ok).sum())
    lines = [f"{result.source}: {who}{st.status.upper()} ({counts['fail']} fail, "
             f"{counts['warn']} warn, {counts['pass']} pass, {counts['skip']} skip; "
             f"{rejected} of {result.n_frames} frames rejected)"]
    rows = [r for r in result.rows if not brief or r.status != "pass"]
    if not rows:
        return lines
    width = max(len(r.check) for r in rows)
    lines.append(f"  {'status':6s}  {'check':{width}s}  {'value':>12s}  {'limit':>12s}  {'frames':>6s}  message")
    for r in rows:
        status = r.status.upper() if r.status in ("fail", "warn") else r.status
        lines.append(f"  {status:6s}  {r.check:{width}s}  {_number(r.value, r.unit):>12s}  "
                     f"{_number(r.limit, r.unit):>12s}  {r.frames:>6d}  {r.message}")
        if r.suggestion:
            lines.append(f"  {'':6s}  {'':{width}s}  suggestion: {r.suggestion}")
    return lines


def _inputs(items: list[str]) -> list[Path]:
    from pipeline.errors import ConfigError

    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(p.rglob("*.mcap"))
        elif p.exists():
            out.append(p)
        else:
            raise ConfigError("inputs", f"{item}: no such file or folder")
    return out


def run(args: argparse.Namespace) -> int:
    from pipeline.config import Config
    from pipeline.mapping import MarkerMapping
    from pipeline.stages import load

    config = Config.load(args.config)
    mapping_file = args.mapping or config.params("run").mapping  # as `ttpipe run` resolves it
    mapping = MarkerMapping.from_toml(mapping_file) if mapping_file else None
    failed = 0
    paths = _inputs(args.inputs)
    for k, path in enumerate(paths):
        if k:
            print()
        try:
            trial = load.run(path, strict=config.params("run").strict, mapping=mapping)
        except TtpipeError as exc:
            print(f"{path}: cannot be read: {exc}")
            failed += 1
            continue
        result, why = check_trial(trial, config)
        for line in format_qc(result, trial.info, args.brief):
            print(line)
        try:
            MarkerMapping.from_dict(trial.info.mapping, trial.source).check(
                trial.markers.labels, trial.source)
        except TtpipeError as exc:
            print(f"  note: ttpipe run cannot compute this trial's angles: {_why(exc)}")
        for stage in ("landmarks", "frames"):
            if stage in why:
                print(f"  note: {why[stage]}; the checks that need it are skipped")
        if result.status().status == "fail":
            failed += 1
    if len(paths) > 1:
        print(f"\n{len(paths) - failed} of {len(paths)} recording(s) without a failing check")
    sys.stdout.flush()
    return 1 if failed else 0
