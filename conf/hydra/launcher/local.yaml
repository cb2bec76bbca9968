# A sweep's jobs in parallel processes on this machine (hydra-joblib-launcher, the `sweep` extra:
# requirements-sweep.lock). Select with hydra/launcher=local; set OMP_NUM_THREADS=1 so that
# n_jobs processes do not each start as many threads as there are cores.
defaults:
  - joblib
n_jobs: 2          # jobs run at once (processes); -1 = one per CPU core
