# Tiny, for tests and CI: seconds per trial. Results mean nothing.
name: smoke
world:
  heightmap_px: 32
  n_rotations: 4
  max_trial_actions: 8
spotq:
  trunk: small
  trunk_width: 8
  train_actions: 12
  trial_actions: 6
  optimizer: adam
  lr: 1.0e-3
  checkpoint_every_s: 0.0
  eval_trials: 1
transporter:
  n_pick_rotations: 4
  n_place_rotations: 4
  crop_px: 16           # 8 px shrinks to 1x1 at the 1/8 bottleneck: a flat kernel
  width_mult: 0.125
  train_steps: 4
eval:
  trials: 2
