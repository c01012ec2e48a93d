"""``ttpipe view``: a trial as a Foxglove-ready MCAP (3-D scene, frames, angles, phases, forces).

Layers, each importing only those below it:

- :mod:`pipeline.view.results`: the trial's recording and stage results, computed with the
  cache (:func:`trial_results`) or read from a run's output folder (:func:`read_results`);
- :mod:`pipeline.view.geometry`: what is drawn, in the laboratory frame as recorded (left
  trials mirrored back), as whole-trial NumPy arrays;
- :mod:`pipeline.view.messages`: the messages of a block of frames, in Foxglove's published
  schemas and ttpipe's ``schemas/ttpipe_view.proto``;
- :mod:`pipeline.view.writer`: the MCAP file, streamed block by block;
- :mod:`pipeline.view.layout`: a Foxglove layout for these topics.
"""

from pipeline.view.layout import LAYOUT_NAME, layout, write_layout
from pipeline.view.results import TrialResults, read_results, trial_results
from pipeline.view.writer import ViewSummary, write_view

__all__ = [
    "LAYOUT_NAME",
    "TrialResults",
    "ViewSummary",
    "layout",
    "read_results",
    "trial_results",
    "write_layout",
    "write_view",
]
