# @package _global_
# The held-out test task (the fold): `fold=vertical_square`. SSR embeds with the other three tasks' policies.
fold: vertical_square
