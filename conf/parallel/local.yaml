# Dask: a LocalCluster with one worker per core unless `scheduler` is set
# (e.g. tcp://host:8786 for an existing cluster).
scheduler: null
n_workers: null          # null: one per core
threads_per_worker: 1
