# Resumable shard folders (data/ocp/<set>, data/ceiling). A run whose configuration
# differs from the finished shards it finds stops and keeps them, unless this is true:
# then they are discarded and the run starts over (dvc checkout restores committed data).
overwrite: false
