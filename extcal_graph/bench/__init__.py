"""Benchmarks and evaluation against simulator truth: the last stage of the flow (it may import
every other stage; nothing in the package imports it).

- harness: one "render rig -> observe -> calibrate -> compare with truth" path for the
  accuracy tests, scripts/eval_accuracy.py, scripts/false_accept.py and scripts/bench/seed_job.py
- accuracy: per-camera rows and the summary of docs/accuracy.md
- analysis: the recorded benchmark run of docs/benchmarks.md: seeds, pooled noise model, CRLB
- figures: the plots of docs/benchmarks.md (scripts/bench/report.py writes the page from
  scripts/bench/benchmarks_template.md)
"""
