"""Stage 1, load: read one trial MCAP into a :class:`~pipeline.io.trial.Trial`.

The load stage's cache is the input itself: its key is the MCAP file's content digest (plus
the parameters below), and its result is re-read from the file when a downstream stage misses.
A mapping given at run time (``ttpipe run --mapping``) replaces the file's mapping here, so
every downstream key depends on it.
"""

from __future__ import annotations

import os
from typing import Any

from pipeline.io import read_trial
from pipeline.io.trial import Trial
from pipeline.mapping import MarkerMapping

VERSION = "1"

__all__ = ["VERSION", "run"]


def run(
    path: str | os.PathLike[str],
    strict: bool = False,
    mapping: MarkerMapping | dict[str, Any] | None = None,
) -> Trial:
    """Read ``path``; with ``mapping``, replace the trial's marker mapping.

    Parameters
    ----------
    path
        The trial MCAP file.
    strict
        Raise on salvageable problems (e.g. a truncated file) instead of returning a partial trial.
    mapping
        Optional run-time mapping overriding the one stored in the file.
    """
    trial = read_trial(path, strict=strict)
    if mapping is not None:
        m = mapping if isinstance(mapping, MarkerMapping) else MarkerMapping.from_dict(mapping)
        trial = trial.with_info(mapping=m.to_dict())
    return trial
