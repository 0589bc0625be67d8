"""extcal-graph: joint factor-graph extrinsic calibration of RGB-D / stereo depth cameras."""

__version__ = "0.1.0"
