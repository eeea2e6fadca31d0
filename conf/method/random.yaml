# Uniformly random actions: a lower sanity bound.
name: random
options: {}
