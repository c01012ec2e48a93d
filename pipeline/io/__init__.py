"""Input and output: MCAP, Parquet, C3D and SmartWheel files. Knows nothing of shoulders."""

from pipeline.io.trial import MarkerStream, Trial, TrialInfo, WheelStream

__all__ = ["MarkerStream", "Trial", "TrialInfo", "WheelStream"]
