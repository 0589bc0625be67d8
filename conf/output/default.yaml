# Outputs, all beside the JSON (docs/output-json.md, docs/report.md).
json: null               # result path; null = result.json in the Hydra run folder
html: true               # report.html (self-contained) + figures/
cloud: true              # cloud.ply: every camera's depth fused in the world frame
cloud_pixel_stride: 2
preview: false           # true: open a window with the fused cloud (needs a display)
legacy_keys: false       # true: also the seed's JSON key names (docs/legacy-cli.md)
