name: row
ideal_actions: 4        # paper Sec. C.2: ideal is 4 actions for rows
place_dilation_m: 0.05
