name: stack
ideal_actions: 6
place_dilation_m: 0.0   # SPOT-Q place mask: object pixels dilated 3x3 (original: 0.00 for stack)
place_release_m: 0.05   # place release: block bottom 5 cm above the surface (original over_block place; docs/original_protocol.md)
