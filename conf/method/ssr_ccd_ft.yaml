# SSR-CCD with fine-tuned embedding functions (the authors' later variant, docs/original_protocol.md §6):
# each of the other three tasks' SPOT-Q policies fine-tuned 333 steps on this fold's N demos by
#   python -m ssr.finetune fold=<fold> profile=<profile> seed=<policy_seed>
# Table 4 counts the 3 x 333 fine-tuning steps as train_steps and the demos' 12 actions.
name: ssr_ccd_ft
options:
  finetune: all                # all: trunk + head fine-tuned (the original); head: the train=head ablation
  checkpoint_dir: null         # where the fine-tuned checkpoints are (default: the repo's checkpoints/)
  ccd_reference: demo_action   # paper; "test_match" is the original code's variant (docs/original_protocol.md §6)
  smooth_sigma_px: 0.0         # >0: Gaussian smoothing of the distance maps (the original used 3 px at 2 mm)
  cache_dir: null              # optional on-disk cache of demo ASEs
  demo_set: null               # a named demo set (python -m ssr.demos ... set=NAME); null: the default demos
  original_code: false         # true: every original-code handicap below for this mode (docs/original_code.md)
  demo_history: real           # "copies": demo depth-history channels are copies of the current frame (original code)
  drop_unstack_grasp: false    # true: the unstack policy is never chosen for a grasp (original code; CCD only, no-op in L2CD)
  rematch_rotations: all       # "demo_action": the CCD re-match searches the demo map at a_d's rotation only (original code)
