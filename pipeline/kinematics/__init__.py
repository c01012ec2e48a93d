"""Pure numpy kinematics: rigid fits, ISB frames, Euler YXY and Tilt-and-Torsion angles.

Nothing here knows about MCAP, Parquet or files. Arrays are float64; angles are in degrees
at the API edge; rotations are (N, 3, 3) matrices.
"""

from pipeline.kinematics.rigid import fit_rigid, reference_from_frames, transform_points

__all__ = ["fit_rigid", "reference_from_frames", "transform_points"]
