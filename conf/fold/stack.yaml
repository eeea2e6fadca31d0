# @package _global_
# The held-out test task (the fold): `fold=stack`. SSR embeds with the other three tasks' policies.
fold: stack
