# ROS 2 bags (.mcap / .db3) of the zed-ros2-wrapper topics, read with rosbags (no ROS install).
kind: rosbag2
path: ???
topics:                          # null = the wrapper's default names (docs/recordings-zed.md)
  image: null                    # e.g. source.topics.image=/front/zed_node/rgb/color/rect/image
  depth: null
  confidence: null
  camera_info: null
depth: true
