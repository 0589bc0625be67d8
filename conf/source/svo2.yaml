# ZED .svo2 without the SDK (docs/recordings-zed.md): MCAP + H.264/H.265 side-by-side, depth by
# stereo matching. path: one .svo2 per camera, or a folder of them.
kind: svo2
path: ???
conf: null                       # SN<serial>.conf or a folder of them (default: beside each file)
depth: true
depth_confidence_threshold: null
resolution: null
