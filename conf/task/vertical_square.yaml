name: vertical_square
ideal_actions: 6
place_dilation_m: 0.05
place_release_m: 0.05   # as stack (over_block)
