# @package hydra.sweeper
# The sweep's own sweeper (ssr/sweeper.py): Hydra's basic sweeper (lists, glob(), choice(), range()),
# plus `all` for method= and fold=, checks of every job before any starts, failures listed at the end
# instead of stopping the other jobs, and a closing method x fold table of successes.
_target_: hydra_plugins.ssr_sweeper.SSRSweeper
max_batch_size: null
params: null
