# ZED .svo/.svo2 through the ZED SDK (pyzed.sl, installed by the SDK; needs CUDA).
kind: zed_sdk
path: ???
depth_mode: null                 # e.g. NEURAL (the SDK default)
depth_confidence_threshold: null # set explicitly; the SDK default changed across versions
texture_confidence_threshold: null
