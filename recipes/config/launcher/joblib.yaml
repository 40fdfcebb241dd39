# hydra-joblib-launcher: `jobs` runs at a time in loky worker processes on this machine, each with
# max(1, cores // jobs) threads (threads_per_job overrides it). The recipe's data step is done
# before the launch (prepare_data), so parallel runs never generate the same dataset.
name: joblib
plugin: joblib
threads: null  # null: max(1, cores // jobs)
params:
  n_jobs: ${jobs}
  batch_size: 1  # one run per dispatch: long, unequal jobs
