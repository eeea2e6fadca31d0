# python -m ssr.pretrain task=<task|all> profile=<profile> seed=<k> [key=value ...]   (or: ssr-pretrain ...)
# Always a Hydra multirun (no -m needed) on the project's sweeper (ssr/harness/sweeper.py): one job per
# (task, seed). task and profile are config groups and sweep the Hydra way: task=row,stack
# task=glob(*stack) task=choice(row,unstack) task=all; seed=0,1,2 or seed=range(3). Profile keys
# are overridden with their path, e.g. profile.spotq.train_actions=2000, and a misspelt key is one
# line. Every job is checked before any starts; a failed job does not stop the others.
# Parallel: hydra/launcher=joblib hydra.launcher.n_jobs=2; cluster: hydra/launcher=slurm.
# `--cfg job task=row` prints one job's config; `--help` lists every choice and key.
defaults:
  - pretrain_schema
  - task: stack             # conf/task/: stack, row, unstack, vertical_square, or all
  - profile: cpu            # conf/profile/<name>.yaml
  - override hydra/sweeper: ssr
  - _self_

seed: 0                     # training seed: network init, exploration, training scenes -> spotq-<task>-s<seed>.pt
run_dir: runs/pretrain      # resume state and learning curves: <run_dir>/<profile>/<task>/s<seed>/
checkpoint_dir: checkpoints # shipped models: <checkpoint_dir>/<profile>/spotq-<task>-s<seed>.pt (+ .json sidecar)
                            # (both relative to the repository root unless absolute)
device: auto                # auto (cuda when available), cpu, cuda, cuda:N
threads: null               # torch threads per job: null = profile.spotq.threads (1 for cpu); 0 = auto
                            # (SLURM_CPUS_PER_TASK, else the launcher's cpus_per_task, else CPU affinity / n_jobs)
progress_bar: true

hydra:
  mode: MULTIRUN
  sweeper:
    app: ssr.pretrain:APP   # pretraining's hooks for ssr/harness/sweeper.py (checks, labels, the Ctrl-C line)
  job:
    chdir: false
  sweep:
    dir: ${run_dir}/.hydra/${now:%Y%m%d-%H%M%S}
    subdir: ${profile.name}/${task.name}/s${seed}
  help:
    app_name: ssr.pretrain
    header: "ssr.pretrain: SPOT-Q pretraining, one job per (task, seed); resumes, and skips finished runs."
    footer: "Writes <run_dir>/<profile>/<task>/s<seed>/ and <checkpoint_dir>/<profile>/spotq-<task>-s<seed>.pt. Docs: README.md (Usage)."
    template: |-
      ${hydra.help.header}

      Choices (each sweeps: a,b  glob(*)  choice(a,b); task also takes all):
        task=${ssr_choices:task}
        profile=${ssr_choices:profile}
        hydra/launcher=basic,joblib,submitit_local,submitit_slurm,${ssr_choices:hydra/launcher}

      Keys (key=value; seed=0,1,2 sweeps; profile.spotq.train_actions=2000 style overrides reach into the profile):
      $CONFIG
      ${hydra.help.footer}
