# The built-in simulated rig (no files needed): a 600 mm box seen by ZED 2i cameras at 1080p.
kind: sim
cameras: 4
frames: 10
seed: 0
path: null
