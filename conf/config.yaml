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
  - experiment: improved
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

artifacts_dir: artifacts/${experiment}   # every input and output lives under it
seed: 0
force: false      # rerun a stage even when its manifest says it is up to date
progress: true    # progress bars (only ever shown on a terminal)
# How stages run (README "Caching"); none of these changes what a stage computes.
cache: true       # reuse the outputs of a stage computed before with the same fingerprint
cache_dir: ${oc.env:KOOPMAN_QUAD_CACHE,artifacts/.cache}   # the stage cache, shared by every artifacts_dir
lock: wait        # a stage folder in use by another run: wait (up to lock_timeout) or fail
lock_timeout: 600 # s, how long to wait for a stage folder or a cache entry another run holds
memory_budget_gib: 8.0  # GiB; a config whose estimated peak memory is larger is refused

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
