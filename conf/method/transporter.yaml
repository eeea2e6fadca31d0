# TransporterNet (Zeng et al. 2020), reimplemented in PyTorch (ssr/methods/transporter/) and trained on
# the test task's own N demos (no task-to-task transfer): python -m baselines.transporter.train fold=<task>
# Sizes, steps and learning rate are in the profile's `transporter:` section.
#
# The paper (Sec. C.3) ran TransporterNet in its own ravens framework and adjusted three ravens settings
# to make the comparison fair: friction 1.0 -> 0.5 (its value), allowed object slippage 1.5 cm -> 1 cm
# (what a block can shift in its Robotiq 2F-85), and the rotation limit 30 deg -> 180 deg. Those
# adjustments do not apply literally here: every method runs in the same PyBullet world, with the same
# parallel-jaw gripper that grasps by finger contact and friction 0.5 (so blocks can slip in every
# method's grasps alike), the same progress observer, and the same action grid with rotations over
# 360 deg. TransporterNet's grasp angles cover 180 deg (a parallel-jaw grasp at yaw phi equals phi + 180)
# and its relative place rotations cover 360 deg.
name: transporter
options:
  checkpoint: null   # a TransporterNet checkpoint file of the fold to evaluate instead (its sidecar beside it)
