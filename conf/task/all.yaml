# Not a task: `task=all` asks the sweeper (ssr/harness/sweeper.py) for one pretraining job per task, in the
# order stack, row, unstack, vertical_square (python -m ssr.pretrain). `--cfg job task=all` shows it
# unexpanded. The other files here are each task's metadata (ssr/world/tasks.py reads them).
name: all
