# Primary config. The schema (types, allowed keys) is stages/config.py; values live in the groups.
# Every stage reads and writes under ${artifacts_dir}; see docs/reliability.md#artifacts.
defaults:
  - base_config
  - vehicle: paper
  - simulate: paper
  - lift: paper
  - identify: ls
  - design: paper
  - evaluate: default
  - controller: [koopman_lqr, pid, local_lqr]   # what evaluate flies, in this order; add koopman_mpc (docs/stages/evaluate.md#koopman-mpc): it doubles evaluate's time
  - estimator: [none, kalman]   # the estimators the controllers may name (controller.<name>.estimator; docs/estimation.md)
  - stress: default
  - rotorpy: null         # our references flown in rotorpy (stages.rotorpy, docs/ingest.md)
  - ingest: null          # flights from a ROS 2 bag, PX4 ULog or CSV (conf/ingest/, docs/ingest.md)
  - divergence: default   # when a closed-loop flight counts as diverged (evaluate, stress)
  - world: ideal          # what the vehicle flies in beyond the rigid body (conf/world/, docs/world.md)
  - experiment: improved
  - study: none            # a sweep preset from conf/study/ (docs/sweeps.md#studies), e.g. study=noise
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

# Every input and output lives under artifacts_dir: artifacts/<experiment> in a single run; in a
# multirun (-m) each job's own folder ${hydra.sweep.dir}/${hydra.sweep.subdir} (docs/sweeps.md).
artifacts_dir: ${job_artifacts_dir:artifacts/${experiment}}
seed: 0
force: false      # rerun a stage even when its manifest says it is up to date
progress: true    # progress bars (only ever shown on a terminal)
# How stages run (docs/reliability.md#caching); none of these changes what a stage computes.
cache: true       # reuse the outputs of a stage computed before with the same fingerprint
cache_dir: ${oc.env:KOOPMAN_QUAD_CACHE,artifacts/.cache}   # the stage cache, shared by every artifacts_dir
lock: wait        # a stage folder in use by another run: wait (up to lock_timeout) or fail
lock_timeout: 600 # s, how long to wait for a stage folder or a cache entry another run holds
memory_budget_gib: 8.0  # GiB; a config whose estimated peak memory is larger is refused

hydra:
  run:
    dir: .
  # A multirun writes only into its sweep folder: sweep.json (stages/sweep.py), Hydra's
  # multirun.yaml, and one artifacts tree per job named after the job's swept overrides (the
  # overrides every job shares are left out of the name by stages.sweep.SweepCallback).
  sweep:
    dir: artifacts/sweeps/${sweep_name}   # sweep_name: conf/study/
    subdir: ${hydra.job.override_dirname}
  output_subdir: null
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [sweep_name, artifacts_dir, force, progress]
  callbacks:
    sweep:
      _target_: stages.sweep.SweepCallback
