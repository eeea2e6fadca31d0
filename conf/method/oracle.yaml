# Scripted demonstrator with privileged access to the block poses: an upper sanity bound.
name: oracle
options: {}
