# A SLURM cluster through submitit: python run.py -m sweep=sigma_c hydra/launcher=slurm
# Every job logs to the same MLflow store: point MLFLOW_TRACKING_URI (or mlflow.tracking_uri)
# at a shared `mlflow server` or a SQLite file on a shared filesystem.
defaults:
  - submitit_slurm

timeout_min: 30
cpus_per_task: 2
mem_gb: 4
nodes: 1
tasks_per_node: 1
partition: null
array_parallelism: 32
