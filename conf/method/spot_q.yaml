# The ceiling: the test task's own SPOT-Q policy, greedy (trained on the test task: not a transfer method).
name: spot_q
options:
  checkpoint: null   # a SPOT-Q checkpoint file of the fold's task to evaluate instead (its sidecar beside it)
