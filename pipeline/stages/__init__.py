"""The pipeline's stages, one module each; every stage is a pure function of its inputs.

========== ==================================================================================
load       read one MCAP trial (:mod:`pipeline.stages.load`)
sync       SmartWheel samples on the marker clock (:mod:`pipeline.stages.sync`)
landmarks  landmarks from markers and rigid clusters, gaps, mirroring (:mod:`.landmarks`)
frames     trunk and humerus frames, humerus-in-trunk rotation (:mod:`.frames`)
angles     Euler YXY and Tilt-and-Torsion angles (:mod:`.angles`)
phases     pushes and recoveries from the SmartWheel (:mod:`.phases`)
stats      per-cycle, per-participant and cohort statistics, profiles (:mod:`.stats`)
========== ==================================================================================
"""

from __future__ import annotations

import hashlib
from functools import cache
from pathlib import Path

#: Manual stage versions: bump one when the meaning of its output changes.
_MANUAL = {"load": "1", "sync": "1", "landmarks": "1", "frames": "1", "angles": "1", "phases": "1", "stats": "1"}

_HERE = Path(__file__).resolve().parent


@cache
def _code_digest(stage: str) -> str:
    """Digest of the code a stage's result depends on: its module and the kinematics package."""
    h = hashlib.sha256()
    files = [_HERE / f"{stage}.py", *sorted((_HERE.parent / "kinematics").glob("*.py"))]
    if stage == "phases":
        files.append(_HERE.parent / "offsets.py")
    if stage == "landmarks":
        files.append(_HERE.parent / "filters.py")
    if stage == "sync":
        files.append(_HERE.parent / "signal.py")
    for f in files:
        if f.is_file():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


class _Versions(dict):
    """stage -> version string (manual version + code digest), computed on first use."""

    def __missing__(self, stage: str) -> str:
        value = f"{_MANUAL[stage]}-{_code_digest(stage)}"
        self[stage] = value
        return value


STAGE_VERSIONS: dict[str, str] = _Versions()
