# The nominal simulated world.
name: sim
