# python -m ssr.sweep method=ssr_ccd fold=all  (method=all, trials=N, profile=, env=, out=DIR)
# Always a Hydra multirun (no -m needed). Each job is one (method, fold); trials resume.
defaults:
  - sweep_schema
  - method: ssr_ccd
  - profile: cpu
  - env: sim
  - _self_

fold: stack            # held-out test task, or "all" on the command line
trials: null           # default: profile.eval.trials (50 for cpu and paper)
first_trial: 0
out: runs/${profile.name}
threads: 0             # torch threads per job; 0 = cores / parallel jobs
progress_bar: true

hydra:
  mode: MULTIRUN
  job:
    chdir: false
  sweep:
    dir: ${out}/.hydra/${now:%Y%m%d-%H%M%S}
    subdir: ${method.name}/${fold}
