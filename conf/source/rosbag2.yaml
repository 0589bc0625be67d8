# ROS 2 bags (.mcap / .db3) of the zed-ros2-wrapper topics, read with rosbags (no ROS install).
kind: rosbag2
path: ???
topics: null                     # {image: ..., depth: ..., confidence: ..., camera_info: ...}
depth: true
