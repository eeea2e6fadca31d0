# The paper's settings (Good Robot / See-SPOT-Run). Meant for a GPU.
name: paper
world:
  heightmap_px: 224     # 2 mm pixels
  n_rotations: 16
spotq:
  trunk: densenet121    # random init unless densenet_weights names a local file
  train_actions: 40000
  explore_decay: 0.9999 # original: 0.9999 when max_train_actions > 20000
  optimizer: sgd
  lr: 1.0e-4
  momentum: 0.9
  weight_decay: 2.0e-5
transporter:
  n_pick_rotations: 16
  n_place_rotations: 36
  crop_px: 64
  width_mult: 1.0
  train_steps: 40000
eval:
  trials: 50
