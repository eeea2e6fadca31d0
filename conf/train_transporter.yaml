# python -m baselines.transporter.train fold=<task|all> profile=<profile> seed=<k> [key=value ...]
# Always a Hydra multirun (no -m needed) on the project's sweeper (ssr/harness/sweeper.py): one job per
# (fold, seed); fold=all / fold=row,stack / fold=glob(*) and seed=0,1,2 sweep; every job is checked
# before any starts and a failed job does not stop the others. --cfg job prints one job's config.
# Sizes, learning rate and the default step count are in the profile's `transporter:` section.
defaults:
  - train_transporter_schema
  - profile: cpu
  - fold: stack             # conf/fold/: the test task whose own demos it trains on, or "all"
  - override hydra/sweeper: ssr
  - _self_

seed: 0                     # network init, sampling and augmentation -> transporter-<fold>-s<seed>.pt
steps: null                 # optimiser steps (batch 1); null = profile.transporter.train_steps; more extends a run
n_demos: null               # null = profile.eval.n_demos
fresh: false                # ignore the resume state and start over
run_dir: runs/transporter   # resume states: <run_dir>/<profile>/<fold>/s<seed>/resume.pt
checkpoint_dir: checkpoints # <checkpoint_dir>/<profile>/transporter-<fold>-s<seed>.pt (+ .json sidecar)
demo_dir: demos             # <demo_dir>/<profile>/<fold>/demo_<i>.mcap (all relative to the repository root unless absolute)
demo_set: null              # a named demo set (python -m ssr.demos ... set=NAME): trains on demos/sets/NAME, ships under checkpoints/sets/NAME
progress_bar: true

hydra:
  mode: MULTIRUN
  sweeper:
    app: ssr.train_transporter:APP   # the hooks for ssr/harness/sweeper.py (checks, labels, the Ctrl-C line)
  job:
    chdir: false
  sweep:
    dir: ${run_dir}/.hydra/${now:%Y%m%d-%H%M%S}
    subdir: ${profile.name}/${fold}/s${seed}
  help:
    app_name: baselines.transporter.train
    header: "baselines.transporter.train: TransporterNet on a fold's own demos, one job per (fold, seed); resumes, and skips finished runs."
    footer: "Writes <run_dir>/<profile>/<fold>/s<seed>/ and <checkpoint_dir>/<profile>/transporter-<fold>-s<seed>.pt. Docs: README.md (Usage)."
    template: |-
      ${hydra.help.header}

      Choices (each sweeps: a,b  glob(*)  choice(a,b); fold also takes all):
        fold=${ssr_choices:fold}
        profile=${ssr_choices:profile}
        hydra/launcher=basic,joblib,submitit_local,submitit_slurm,${ssr_choices:hydra/launcher}

      Keys (key=value; seed=0,1,2 sweeps; profile.transporter.lr=3e-4 style overrides reach into the profile):
      $CONFIG
      ${hydra.help.footer}
