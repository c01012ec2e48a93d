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

How they connect, what each is cached as and what parameters each takes is declared once, in
:mod:`pipeline.graph`. ``STAGE_VERSIONS`` (node -> code version, from that declaration) is
kept here for readers of earlier releases.
"""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "STAGE_VERSIONS":
        from pipeline import graph

        return {s.name: graph.stage_version(s.name) for s in graph.STAGES}
    raise AttributeError(f"module 'pipeline.stages' has no attribute {name!r}")
