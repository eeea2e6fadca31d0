# @package hydra.launcher
# SLURM through submitit: python -m ssr.sweep method=all fold=all hydra/launcher=slurm hydra.launcher.partition=...
# (the same for python -m ssr.pretrain task=all ... and python -m ssr.finetune fold=all ...)
defaults:
  - submitit_slurm
timeout_min: 120
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 24
