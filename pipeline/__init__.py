"""ttpipe: shoulder Tilt-and-Torsion and ISB Euler YXY angles from MCAP recordings.

The package is layered; imports only point down:

- ``pipeline.kinematics``: pure numpy math (frames, Euler YXY, Tilt-and-Torsion).
- ``pipeline.io``: MCAP, Parquet, C3D and SmartWheel readers and writers.
- ``pipeline.stages``: the pure per-trial stages (load, sync, landmarks, frames, angles,
  phases, stats).
- ``pipeline.runner`` and ``pipeline.cli``: scheduling, caching and the ``ttpipe`` command.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
