name: row
ideal_actions: 4        # paper Sec. C.2: ideal is 4 actions for rows
place_dilation_m: 0.05
place_release_m: 0.01   # place release: block bottom 1 cm above the surface (original plain place; docs/original_protocol.md)
