name: unstack
ideal_actions: 6
place_dilation_m: null  # SSR-era code does not mask unstack places at all
place_release_m: 0.01   # as row (plain place)
