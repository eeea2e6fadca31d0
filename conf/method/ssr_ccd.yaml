# See-SPOT-Run with Cycle Consistency Distance (paper Alg. 1 + 2).
# Embedding functions: the SPOT-Q policies of the other three tasks; demos: the fold's N demos.
name: ssr_ccd
options:
  ccd_reference: demo_action   # paper; "test_match" is the original code's variant (docs/original_protocol.md §6)
  smooth_sigma_px: 0.0         # >0: Gaussian smoothing of the distance maps (the original used 3 px at 2 mm)
  cache_dir: null              # optional on-disk cache of demo ASEs
  demo_set: null               # a named demo set (python -m ssr.demos ... set=NAME); null: the default demos
  original_code: false         # true: every original-code handicap below for this mode (docs/original_code.md)
  demo_history: real           # "copies": demo depth-history channels are copies of the current frame (original code)
  drop_unstack_grasp: false    # true: the unstack policy is never chosen for a grasp (original code; CCD only, no-op in L2CD)
  rematch_rotations: all       # "demo_action": the CCD re-match searches the demo map at a_d's rotation only (original code)
  masks: true                  # the test task's SPOT-Q masks on live and demo maps (original code); false = ablation
  tie_break: first             # exact score ties: "first" pair (original argmin order) or "l2cd"
  embedders: null              # SPOT-Q checkpoint files to embed with, in pair order (default: the other tasks')
