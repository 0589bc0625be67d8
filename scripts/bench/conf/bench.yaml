# scripts/bench/seed_job.py: one simulated rig (seed) per job; docs/benchmarks.md.
# Multirun: uv run python scripts/bench/seed_job.py -m seed='range(0,50)' \
#               hydra/launcher=joblib hydra.launcher.n_jobs=2
defaults:
  - _self_

seed: 0
cameras: 4                 # default rig (extcal_graph.sim.default_rig)
frames: 10                 # the CLI's default simulated session (conf/source/sim.yaml)
out_dir: outputs/bench     # seeds/seed_XXXX.json + .npz are written here
seed_detector: subpix      # the old method is also run on OpenCV corners with this refinement

robustness:
  seeds: 12                # seeds below this also run the robustness sweep
  methods: [old, robust_conf_best, graph]
  corner_outlier_fraction: [0.05, 0.10, 0.20, 0.30]
  depth_outlier_fraction: [0.05, 0.10, 0.20, 0.30]
  depth_scale_bias: [0.0025, 0.005, 0.0075, 0.01]
  distractors: [1, 2]      # spare prints with a map id on the floor (rendered)

hydra:
  job:
    chdir: false
  job_logging:
    root:
      level: WARNING
  run:
    dir: ${out_dir}/hydra/run
  sweep:
    dir: ${out_dir}/hydra/multirun
    subdir: seed_${seed}
