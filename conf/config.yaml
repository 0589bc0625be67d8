# extcal-graph configuration. The settings and their defaults are defined once, as structured
# configs (extcal_graph/config.py, registered in Hydra's ConfigStore); this file only picks the
# groups. Every key is documented in docs/configuration.md; `extcal-graph --cfg job` prints them.
defaults:
  - extcal_graph_schema
  - source: sim
  - markers: box
  - solver: lm            # Levenberg-Marquardt (SolverConfig)
  - gates: default        # docs/gates.md (GateConfig)
  - output: default
  - _self_

hydra:
  job:
    chdir: false
