# The grid study (issue 21): the cpu profile with finer rotations, 64 px (7 mm) x 16 rotations
# (22.5 deg; 8 distinct jaw angles instead of 4). Its policies, TransporterNets and demos are made
# for it under its own name (checkpoints/grid64r16/, demos/grid64r16/).
defaults:
  - cpu
  - _self_
name: grid64r16
checkpoints: null    # its own checkpoints/<name>/, not the cpu profile's folder
world:
  n_rotations: 16
transporter:
  n_pick_rotations: 16
  n_place_rotations: 16
