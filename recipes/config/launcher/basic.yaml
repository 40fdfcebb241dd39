# Hydra's basic launcher: the runs of a multirun one after the other in one process, each with
# all the cores (train.threads = the cores available, unless threads_per_job is set).
name: basic
plugin: null  # hydra/launcher=<plugin>; null keeps hydra's default (basic) launcher
threads: null  # null: the cores available
params: {}  # hydra.launcher.<key>=<value> overrides
