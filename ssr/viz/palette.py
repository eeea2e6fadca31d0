"""The viewers' one palette (8-bit RGB): the Rerun view and the trial videos draw with these.

The Foxglove annotations inside a record have their own colours (``ssr.records.annotations``):
they are part of the record's bytes, so they stay as written.
"""
MATCH_RGB = {True: (60, 200, 90), False: (255, 200, 0)}      # a_d -> a_l: chosen green, others yellow
REMATCH_RGB = {True: (70, 150, 255), False: (255, 90, 200)}  # a_l -> a_rematch (and CCD): blue / pink
FRAME_RGB = {True: (255, 200, 0), False: (150, 150, 150)}    # a pair's frame: chosen / other
A_D_RGB = (255, 255, 255)                                    # the demo action
ACTION_RGB = (255, 40, 40)                                   # the executed action
CHOSEN_RGB = (255, 200, 0)
NORMAL_RGB = (70, 150, 255)
POINTS_RGB = (255, 60, 200)                                  # a decision's extra points
BG, FG, DIM = (24, 24, 28), (235, 235, 235), (150, 150, 150)  # video background, text, dimmed text
