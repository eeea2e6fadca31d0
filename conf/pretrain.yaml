# python -m ssr.pretrain task=<task|all> profile=<profile> [section.key=value ...]
# Profile keys are overridden with their section prefix, e.g. spotq.train_actions=2000.
task: stack                 # stack, row, unstack, vertical_square, or all (trained one after another)
profile: cpu                # conf/profile/<name>.yaml
seed: 0                     # training seed: network init, exploration, training scenes -> spotq-<task>-s<seed>.pt
run_dir: runs/pretrain      # resume state and learning curves: <run_dir>/<profile>/<task>/
checkpoint_dir: checkpoints # shipped models: <checkpoint_dir>/<profile>/spotq-<task>.pt (+ .json sidecar)
device: auto                # auto (cuda when available), cpu, cuda
progress_bar: true
