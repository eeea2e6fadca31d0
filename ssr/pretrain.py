"""Pretrain SPOT-Q policies (RLBD step I), as a Hydra multirun (no ``-m`` needed).

    python -m ssr.pretrain task=stack profile=cpu seed=0              # or: ssr-pretrain ...
    python -m ssr.pretrain task=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2
    python -m ssr.pretrain task=all hydra/launcher=slurm hydra.launcher.partition=P
    python -m ssr.pretrain task=row profile=smoke profile.spotq.train_actions=2000
    python -m ssr.pretrain --cfg job task=row                         # one job's config; --help

Each job is one (task, seed): ``SpotQTrainer`` trains it with resume state and learning curves
in ``<run_dir>/<profile>/<task>/s<seed>/`` and ships ``<checkpoint_dir>/<profile>/spotq-<task>-s<seed>.pt``
with its sidecar (``ssr.methods.spotq.trainer``; both paths relative to the repository root unless
absolute). ``task`` is the config group conf/task/ (``task=row,stack``, ``task=glob(*stack)``,
``task=choice(row,unstack)``, ``task=all``: the four tasks) and ``seed`` sweeps like the sweep's
``policy_seed`` (``seed=0,1,2``, ``seed=range(3)``). Profile keys are overridden as
``profile.<section>.<key>=value`` and checked against the typed schema (``ssr.core.config``).

The project's sweeper (``ssr.harness.sweeper``) checks every job before any starts (one line, exit 2),
keeps going when a job fails and lists the failures at the end (exit 1), and turns Ctrl-C into
one line with the resume command. Re-running the same command resumes each interrupted run from
its last resume state; a finished run is not retrained. Each finished job prints one JSON line
(task, profile, seed, actions, train_steps, success_rate, success_rate_n, wall_time_s, sha256).
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Optional, Sequence

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from ssr.core.config import TASKS, Profile
from ssr.core.provenance import REPO
from ssr.harness.sweeper import (
    App,
    BadInput,
    JobFailed,
    check_group_names,
    check_name,
    check_profile,
    die_with_parent,
    hydra_app,
    nonempty_dirs,
    runs_kept,
    typed,
    writable_dir,
)
from ssr.world.tasks import TASK_SPECS, TaskCfg

PROG = "python -m ssr.pretrain"
SUMMARY_KEYS = ("task", "profile", "seed", "actions", "train_steps", "success_rate", "success_rate_n", "wall_time_s",
                "sha256")
DEVICES = ("auto", "cpu", "cuda")


@dataclass
class PretrainCfg:
    task: TaskCfg = field(default_factory=TaskCfg)
    profile: Profile = field(default_factory=Profile)
    seed: int = 0
    run_dir: str = "runs/pretrain"
    checkpoint_dir: str = "checkpoints"
    device: str = "auto"
    threads: Optional[int] = None
    progress_bar: bool = True


ConfigStore.instance().store(name="pretrain_schema", node=PretrainCfg)


@dataclass
class PretrainJob:
    """One (task, seed) run, checked (:func:`resolve`). Paths are absolute."""

    task: str
    seed: int
    profile: Profile
    run_dir: Path           # <run_dir>/<profile>/<task>/s<seed>: resume.pt, learning_curve.csv/png
    checkpoint_dir: Path    # root of the shipped checkpoints: <checkpoint_dir>/<profile>/spotq-<task>-s<seed>.pt
    device: str
    threads: int | None     # None: profile.spotq.threads; 0: auto (ssr.sweep.job_threads)
    progress_bar: bool

    @property
    def label(self) -> str:
        return f"{self.task}/s{self.seed}"

    @property
    def checkpoint(self) -> Path:
        from ssr.methods.spotq.policy import checkpoint_path

        return checkpoint_path(self.task, self.profile.name, self.checkpoint_dir, self.seed,
                               self.profile.checkpoint_folder)


def resolve(cfg: DictConfig) -> PretrainJob:
    """Check one job's composed config and return it typed; BadInput names what is wrong."""
    c: PretrainCfg = typed(cfg, PretrainCfg, PROG)
    task = c.task.name
    check_name("task", task, TASKS, PROG)
    info = TASK_SPECS[task]
    for key in ("ideal_actions", "place_dilation_m", "place_release_m"):
        if getattr(c.task, key) != getattr(info, key):
            raise BadInput(f"task.{key}={getattr(c.task, key)}: task metadata comes from conf/task/{task}.yaml, "
                           "which every app reads (masks, scores); change it there, not on the command line")
    check_profile(c.profile)
    if c.seed < 0:
        raise BadInput(f"seed={c.seed}: training seeds are >= 0")
    if c.device not in DEVICES and not c.device.startswith("cuda:"):
        raise BadInput(f"device={c.device!r}; valid: {', '.join(DEVICES)}, cuda:N")
    if c.threads is not None and c.threads < 0:
        raise BadInput(f"threads={c.threads}: give 1 or more torch threads per job, 0 for auto, or null for "
                       "profile.spotq.threads")
    if c.profile.spotq.threads < 0:
        raise BadInput(f"profile.spotq.threads={c.profile.spotq.threads}: give 1 or more, or 0 for auto")
    nonempty_dirs(c, "run_dir", "checkpoint_dir")
    check_group_names(cfg, "profile")
    run_root, ckpt = REPO / c.run_dir, REPO / c.checkpoint_dir
    writable_dir(run_root, "run_dir", "resume state and learning curves")
    writable_dir(ckpt, "checkpoint_dir", "the shipped checkpoints")
    return PretrainJob(task, int(c.seed), c.profile, run_root / c.profile.name / task / f"s{int(c.seed)}", ckpt,
                       c.device, c.threads, bool(c.progress_bar))


def run_job(cfg: DictConfig) -> dict:
    """Train (or resume, or find finished) one (task, seed) and print its JSON line; returns the
    shipped checkpoint's sidecar. Raises BadInput or JobFailed (one line each)."""
    die_with_parent()
    job = resolve(cfg)
    from ssr.core.checkpoints import CheckpointError
    from ssr.harness.claims import exclusive
    from ssr.harness.jobs import bar_position, job_threads
    from ssr.methods.spotq.trainer import ResumeError, pretrain

    threads = job_threads(job.threads if job.threads is not None else job.profile.spotq.threads)
    profile = replace(job.profile, spotq=replace(job.profile.spotq, threads=threads))  # the trainer sets it
    try:
        with exclusive(job.checkpoint, f"{job.task} seed {job.seed}"):
            meta = pretrain(job.task, profile, run_dir=job.run_dir, checkpoint_dir=job.checkpoint_dir,
                            device=job.device, progress_bar=job.progress_bar and sys.stderr.isatty(), seed=job.seed,
                            bar_position=bar_position())
    except (ResumeError, CheckpointError) as e:
        raise JobFailed(str(e).splitlines()[0]) from None
    print(json.dumps({k: meta.get(k) for k in SUMMARY_KEYS}), flush=True)
    return meta


# ------------------------------------------------------------------------ the sweeper's hooks


def _label(cfg: DictConfig) -> str:
    return f"{cfg.task.name}/s{cfg.seed}"


def _interrupted(jobs: Sequence[PretrainJob], t0: float) -> str:
    """How many runs shipped their checkpoint or saved their resume state since t0, and where."""
    kept = runs_kept([j.checkpoint for j in jobs], [j.run_dir / "resume.pt" for j in jobs], t0)
    roots = ", ".join(dict.fromkeys(str(j.run_dir.parent.parent) for j in jobs))
    every = sorted({j.profile.spotq.checkpoint_every_s for j in jobs})
    when = "after every action" if every == [0.0] else f"every {'/'.join(f'{x:g}' for x in every)} s"
    return f"{kept} ({roots}); a run's actions since its last save ({when}) are redone"


APP = App(prog=PROG, script="ssr-pretrain", config_name="pretrain", groups=("task", "profile"), expands=("task",),
          check=resolve, label=_label, summary=lambda results: None, interrupted=_interrupted)


main, cli = hydra_app(APP, run_job)   # python -m ssr.pretrain, ssr-pretrain (ssr.cli)


if __name__ == "__main__":
    from ssr.pretrain import cli as _cli  # run as the module ssr.pretrain, not __main__ (one copy of the schema)

    _cli()
