"""Hydra discovers launchers only in the ``hydra_plugins`` namespace: conncbf's SLURM launcher."""
