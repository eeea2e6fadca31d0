name: unstack
ideal_actions: 6
place_dilation_m: null  # SSR-era code does not mask unstack places at all
