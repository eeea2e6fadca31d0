# A sim-to-real PROXY (not a real cell): what a real RGB-D cell adds, at modest default sizes.
name: shifted
depth_noise_m: 0.002        # 2 mm Gaussian noise per depth pixel (structured-light sensors: 1-3 mm at 1 m)
depth_dropout: 0.02         # 2 % missing depth returns, reported as height 0
color_gain_spread: 0.15     # lighting gain U[0.85, 1.15] per trial
color_shift: 8.0            # per-channel colour shift, std 8 of 255, per trial
camera_offset_m: 0.004      # camera extrinsic error up to 4 mm in xy, per trial
friction_spread: 0.2        # per-block friction x U[0.8, 1.2]
block_size_spread_m: 0.002  # per-block side 5 cm +/- 2 mm
