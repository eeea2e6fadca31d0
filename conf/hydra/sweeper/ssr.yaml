# @package hydra.sweeper
# The apps' own sweeper (ssr/harness/sweeper.py): Hydra's basic sweeper (lists, glob(), choice(), range()),
# plus `all` (method=/fold= for the sweep, task= for pretraining, fold= for fine-tuning), checks of
# every job before any starts, failures listed at the end instead of stopping the other jobs, and
# the app's closing summary. `app` names the app's hooks (module:attribute of an ssr.harness.sweeper.App);
# each app's primary config sets it (conf/sweep.yaml: ssr.sweep:APP).
_target_: hydra_plugins.ssr_sweeper.SSRSweeper
max_batch_size: null
params: null
app: null
