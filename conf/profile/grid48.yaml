# The grid study (issue 21), for the trend: the cpu profile on a coarser grid, 48 px (9.3 mm) x 8
# rotations. Its policies, TransporterNets and demos are made for it under its own name.
defaults:
  - cpu
  - _self_
name: grid48
checkpoints: null    # its own checkpoints/<name>/, not the cpu profile's folder
world:
  heightmap_px: 48
transporter:
  crop_px: 24           # the cpu profile's 22 cm crop at 9.3 mm/px
