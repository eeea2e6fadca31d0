# Default profile: the paper's method scaled to a 2-core laptop (see README "Profiles").
# Numbers here are chosen by measurement (python -m ssr.bench world|spotq); reasons inline.
name: cpu
checkpoints: retrain/cpu  # the policies retrained in the restored world (issue 20); checkpoints/cpu holds the
                          # v2 policies that results/cpu ran until the comparison is re-run (checkpoints/README.md)
world:
  heightmap_px: 64      # 7 mm pixels: a 5 cm block is 7 px; the all-rotation forward stays ~tens of ms
  n_rotations: 8        # 45 deg steps; cubes are 90-deg symmetric, so 0/90 and 45/135 cover every face
spotq:
  trunk: small
  trunk_width: 32
  train_actions: 20000  # the SPOT paper's budget (issue 20): at 10k, vertical_square validation peaked at
                        # 6-8k and fell, and the ceiling stayed at 78%; ~80-95 min per task, two at a time
  eval_trials: 50       # validation seeds for the snapshot choice and the sidecar's success_rate (not test
                        # seeds): at 20 scenes a validation's standard error was ~0.1
  eval_every_actions: 8000  # validate at 8k, then every 4k from half the budget (eval_dense_from): 8k, 12k,
  eval_dense_from: 0.5      # 16k and the final 20k, 200 greedy trials; measured 1.3-3.6 CPU-s per trial, i.e.
                            # ~9% (row) to ~25% (vertical_square, its failures run 30 actions) of training time
  reload_on_decline: true   # the original's reload rule (ssr/methods/spotq/reload.py)
  threads: 1            # train two to four tasks in parallel rather than one with 2 threads
  explore_decay: 0.9996 # the original's rate: epsilon reaches its 0.01 floor near 9.8k actions
  optimizer: adam       # paper: SGD 1e-4, momentum 0.9, over 40k actions; with 2x fewer actions we use
                        # Adam at the same lr (an SGD-vs-Adam comparison at this budget is not yet measured)
  lr: 1.0e-4
eval:
  trials: 50
transporter:
  n_pick_rotations: 8
  n_place_rotations: 8
  crop_px: 32           # 22 cm at 7 mm/px (ravens: 20 cm); a 4x4 bottleneck, so the query kernel has shape
  width_mult: 0.25      # 0.31 s/step at this size on one core (0.78 s at half width)
  train_steps: 1000     # ~5 min per fold on an idle core (0.31 s/step); ravens reports budgets from 1k steps
