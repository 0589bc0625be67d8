# The marker map. path: a parquet (docs/marker-map.md); null = the built-in box below.
path: null
box_size_m: 0.6
tag_size_m: 0.45
