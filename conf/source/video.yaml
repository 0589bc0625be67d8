# One video file per camera (mp4 / mkv / avi / mov through PyAV), its intrinsics and frame times
# (docs/recordings-video.md). path: the video files, or a folder of them.
kind: video
path: ???
intrinsics: null                 # camera.json / camera_array.toml / cameras.yaml / OpenCV yaml; null = beside the videos
timestamps: null                 # a frame-times CSV, or pts; null = <video>.csv, timestamps.csv, else pts
