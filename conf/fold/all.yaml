# @package _global_
# Not a fold: `fold=all` asks the sweeper (ssr/harness/sweeper.py) for one job per task, in the order
# stack, row, unstack, vertical_square. `--cfg job fold=all` shows it unexpanded.
fold: all
