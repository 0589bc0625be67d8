"""The observations layer: what the graph consumes, per camera and frame (tag corners, depth
samples; `data`), and the readers of detections made by other tools that produce it directly
(`detections`: AprilTag bags and the detections parquet; `tagslam`: TagSLAM's yaml files and
bags; their Kalibr-style camera yaml is read by `sources.kalibr_yaml`). Image streams reach
this layer through `extcal_graph.collect` (detect + depth sampling). The data types are
re-exported here; the readers are imported from their modules (they need pyarrow / rosbags)."""

from extcal_graph.observations.data import CameraObservations, DepthSamples, FrameObservation

__all__ = ["CameraObservations", "DepthSamples", "FrameObservation"]
