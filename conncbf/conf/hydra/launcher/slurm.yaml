# Cluster launcher: conncbf sweep ... hydra/launcher=slurm hydra.launcher.partition=<partition>
# hydra-submitit-launcher's submitit_slurm options (timeout_min, cpus_per_task, mem_gb,
# array_parallelism, qos, account, additional_parameters, setup, ...), run by
# conncbf.pipeline.slurm.SlurmLauncher: no sacct noise without accounting, waits for every job,
# marks runs whose job was cancelled / timed out as failed (docs/slurm.md).
defaults:
  - submitit_slurm

_target_: hydra_plugins.conncbf_slurm_launcher.slurm_launcher.SlurmLauncher
timeout_min: 60
cpus_per_task: 1
mem_gb: 4
tasks_per_node: 1
# at most this many runs of the sweep's job array run at once (sbatch --array=0-N%K)
array_parallelism: 256
