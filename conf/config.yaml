# Primary config. The schema (types, allowed keys) is stages/config.py; values live in the groups.
# Every stage reads and writes under ${artifacts_dir}; see README "Artifacts".
defaults:
  - base_config
  - vehicle: paper
  - simulate: paper
  - lift: paper
  - identify: default
  - design: paper
  - evaluate: default
  - controller: [koopman_lqr, koopman_mpc, pid, local_lqr]   # what evaluate flies, in this order
  - stress: default
  - experiment: improved
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

artifacts_dir: artifacts/${experiment}   # every input and output lives under it
seed: 0
force: false      # rerun a stage even when its manifest says it is up to date
progress: true    # progress bars (only ever shown on a terminal)

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
