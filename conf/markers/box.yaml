# The marker map. path: a parquet (docs/marker-map.md); null = the built-in box below.
path: null              # .parquet marker map, or a TagSLAM tagslam.yaml (+ body)
body: wand
box_size_m: 0.6
tag_size_m: 0.45
