# Submitit's local executor: each job a subprocess of this machine, launched and collected the way
# hydra/launcher=slurm does on a cluster. For trying the SLURM path without one.
defaults:
  - submitit_local
timeout_min: 30     # minutes each job may run
cpus_per_task: 1
