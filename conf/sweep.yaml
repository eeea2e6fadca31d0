# python -m ssr.sweep method=ssr_ccd fold=all   (or: ssr-sweep ...)
# Always a Hydra multirun (no -m needed); one job per (method, fold, policy_seed). Every choice
# below sweeps the Hydra way: method=a,b  fold=glob(*)  policy_seed=0,1,2  fold=choice(row,stack);
# `all` works for method= and fold=. `--cfg job method=oracle fold=row` prints one job's config.
defaults:
  - sweep_schema
  - method: ssr_ccd
  - fold: stack          # the held-out test task (conf/fold/), or all
  - profile: cpu
  - env: sim
  - override hydra/sweeper: ssr
  - _self_

policy_seed: 0         # training seed of every learned checkpoint (spotq-<task>-s<k>.pt, transporter-<fold>-s<k>.pt)
trials: null           # default: profile.eval.trials (50 for cpu and paper); first_trial + trials <= 1000
first_trial: 0
out: runs/${profile.name}
overwrite: null        # null: a trial made with other inputs stops the job; changed: redo such trials
threads: 1             # torch threads per job: 1 (default) is the same for every launcher; 0 = auto
                       # (SLURM_CPUS_PER_TASK, else the launcher's cpus_per_task, else CPU affinity / n_jobs)
progress_bar: true
video: null            # first:N (or all): trial_NNN.mp4 beside the first N records (ssr.viz.video)
view: null             # live: stream every finished trial to a Rerun viewer (ssr.viz.rerun.stream_trial)

hydra:
  mode: MULTIRUN
  sweeper:
    app: ssr.sweep:APP   # the sweep's hooks for ssr/harness/sweeper.py: its checks, the closing table, the Ctrl-C line
  job:
    chdir: false
  sweep:
    dir: ${out}/.hydra/${now:%Y%m%d-%H%M%S}
    subdir: ${method.name}/${fold}/s${policy_seed}
  help:
    app_name: ssr.sweep
    header: "ssr.sweep: methods x folds x policy seeds x trials, one MCAP record per trial."
    footer: "Records: OUT/<method>/<fold>/s<policy_seed>/[<env>/]trial_NNN.mcap and OUT/index.jsonl. Docs: README.md (Usage)."
    template: |-
      ${hydra.help.header}

      Choices (each sweeps: a,b  glob(*)  choice(a,b); method and fold also take all):
        method=${ssr_choices:method}
        fold=${ssr_choices:fold}
        profile=${ssr_choices:profile}
        env=${ssr_choices:env}
        hydra/launcher=basic,joblib,submitit_local,submitit_slurm,${ssr_choices:hydra/launcher}

      Keys (key=value; profile.world.friction=0.7 style overrides reach into the profile and env):
      $CONFIG
      ${hydra.help.footer}
