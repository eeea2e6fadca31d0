# The grid study (issue 21): the cpu profile on a finer position grid, 96 px (4.7 mm) x 8 rotations.
# Everything physical stays the cpu profile's; its policies, TransporterNets and demos are made for
# it under its own name (checkpoints/grid96/, demos/grid96/).
defaults:
  - cpu
  - _self_
name: grid96
checkpoints: null    # its own checkpoints/<name>/, not the cpu profile's folder
world:
  heightmap_px: 96
transporter:
  crop_px: 48           # the cpu profile's 22 cm crop at 4.7 mm/px
