"""Input and output: MCAP, Parquet, C3D and SmartWheel files. Knows nothing of shoulders."""

from pipeline.io.mcap_read import read_trial
from pipeline.io.mcap_write import write_trial
from pipeline.io.trial import MarkerStream, Trial, TrialInfo, WheelStream

__all__ = ["MarkerStream", "Trial", "TrialInfo", "WheelStream", "read_trial", "write_trial"]
