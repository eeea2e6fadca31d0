# python -m ssr.finetune fold=<task|all> profile=<profile> [seed=k] [train=all|head] [key=value ...]
# Fine-tunes the fold's three base policies on its demos (docs/original_protocol.md §5 "Fine-tuning").
# Always a Hydra multirun (no -m needed) on the project's sweeper (ssr/harness/sweeper.py): one job per
# (fold, seed); fold=all / fold=row,stack / fold=glob(*) and seed=0,1,2 sweep; every job is checked
# before any starts and a failed job does not stop the others. --cfg job prints one job's config.
defaults:
  - finetune_schema
  - profile: cpu
  - fold: stack             # conf/fold/: the held-out test task whose demos are used, or "all"
  - override hydra/sweeper: ssr
  - _self_

seed: 0                     # base checkpoints spotq-<base>-s<seed>.pt -> spotq-<base>-ft-<fold>-s<seed>.pt
# The recipe (train_offline.py, SSR fine-tuning branch, August 2021):
steps: 333                  # optimiser steps per base policy (batch 1)
lr: 1.0e-5                  # SGD
momentum: 0.9
weight_decay: 2.0e-5
snapshot_every: 25          # a snapshot after every 25 steps ...
loss_window: 5              # ... keeping the one with the lowest mean loss over the 5 steps centred on it
discount: 0.65              # label = progress reward + 0.65 x max masked Q(next demo frame)
trial_reward_bases: [stack] # these base policies get the SPOT trial reward over the demo as their label
train: all                  # all: trunks + head (the original); head: head + final layer, trunks frozen
masked_zero_term: true      # the SPOT-Q trainer's extra Huber(Q(argmax), 0) when the argmax is masked
# Files:
checkpoint_dir: checkpoints # base policies: <checkpoint_dir>/<folder>/spotq-<base>-s<seed>.pt (folder: profile.checkpoints or its name)
out: null                   # fine-tuned models go to <out>/<folder>/ (default: checkpoint_dir)
demo_dir: demos             # <demo_dir>/<profile>/<fold>/demo_<i>.mcap (profile.eval.n_demos of them)
device: cpu
threads: 0                  # torch threads per job; 0 = cores / parallel jobs
progress_bar: true
force: false                # re-train even when a matching fine-tuned checkpoint exists

hydra:
  mode: MULTIRUN
  sweeper:
    app: ssr.finetune:APP   # fine-tuning's hooks for ssr/harness/sweeper.py (checks, labels, the Ctrl-C line)
  job:
    chdir: false
  sweep:
    dir: runs/finetune/.hydra/${now:%Y%m%d-%H%M%S}
    subdir: ${profile.name}/${fold}/s${seed}
  help:
    app_name: ssr.finetune
    header: "ssr.finetune: fine-tune a fold's three base SPOT-Q policies on its demos (ssr_ccd_ft)."
    footer: "Writes <out or checkpoint_dir>/<profile>/spotq-<base>-ft-<fold>-s<seed>.pt (-fthead- for train=head). Docs: README.md (Usage)."
    template: |-
      ${hydra.help.header}

      Choices (each sweeps: a,b  glob(*)  choice(a,b); fold also takes all):
        fold=${ssr_choices:fold}
        profile=${ssr_choices:profile}
        hydra/launcher=basic,joblib,submitit_local,submitit_slurm,${ssr_choices:hydra/launcher}

      Keys (key=value; profile.spotq.trunk_width=8 style overrides reach into the profile):
      $CONFIG
      ${hydra.help.footer}
