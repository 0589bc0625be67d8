# Detections from another tool (docs/detections-input.md): a ROS 1/2 bag of
# apriltag_msgs / apriltag_detector_msgs detection arrays, or the documented detections parquet.
kind: detections
path: ???
intrinsics: null                 # cameras.yaml (kalibr/TagSLAM layout); null = CameraInfo / parquet metadata
corners_image: auto             # bags, CameraInfo intrinsics: raw (K + D) | rectified (P) | auto (by message type)
