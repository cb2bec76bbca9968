# A sweep's jobs as a SLURM job array (hydra-submitit-launcher, the `sweep` extra). Select with
# hydra/launcher=slurm and set the three keys marked must_set for your cluster (docs/sweeps.md):
#   hydra.launcher.partition=<name> hydra.launcher.timeout_min=<minutes> hydra.launcher.mem_gb=<GB>
# Jobs run in the submitting folder; artifacts/ (and the stage cache) must be on a file system
# every node sees. Submitit's own logs go to ${hydra.sweep.dir}/.submitit/<job id>/.
defaults:
  - submitit_slurm
partition: ${must_set:partition}      # SLURM partition (sinfo lists them)
timeout_min: ${must_set:timeout_min}  # minutes each job may run: a full default pipeline takes ~1 min of 2 cores
mem_gb: ${must_set:mem_gb}          # GB of memory per job: 2 is ample for the default sizes
cpus_per_task: 2    # cores per job; keep OMP_NUM_THREADS in `setup` equal to it
tasks_per_node: 1
nodes: 1
array_parallelism: 64   # jobs of the array running at once
setup:              # run in each job's batch script before the job starts
  - export OMP_NUM_THREADS=2 MKL_NUM_THREADS=2 PYTHONHASHSEED=0
