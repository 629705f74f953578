# Cluster launcher: conncbf sweep hydra/launcher=slurm hydra.launcher.partition=...
defaults:
  - submitit_slurm
timeout_min: 60
cpus_per_task: 1
mem_gb: 4
tasks_per_node: 1
