# Detections from another tool (docs/detections-input.md): a ROS 1/2 bag of
# apriltag_msgs/ApriltagArrayStamped, or the documented detections parquet.
kind: detections
path: ???
intrinsics: null                 # cameras.yaml (kalibr/TagSLAM layout); null = CameraInfo / parquet metadata
