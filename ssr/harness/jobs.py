"""The sweep's job loop: one checked :class:`Job` (a method, fold and policy seed over a range of
trials) in three steps, after the policy is built.

1. :func:`plan`: each trial of the range gets its record's path, the identity its summary must
   show, its fingerprint (``ssr.harness.fingerprint``) and the state of the record already there
   (``ssr.harness.runs.inspect``): a :class:`TrialPlan`.
2. :func:`reconcile`: records made with other inputs stop the job, unless ``overwrite=changed``;
   complete trials lose the claims their dead writers left, ``OUT/index.jsonl`` is brought in line
   with their records, and the videos that ``video=first:N`` asks for are written where missing.
3. :func:`execute`: each pending trial is claimed (another sweep may hold it), inspected again
   (another sweep may have finished it), moved to ``OUT/.damaged/`` when damaged, run, and its row
   upserted into the index; then the job's counts are returned.

:func:`run` does the three, with the one-line failures the sweeper lists (``JobFailed``).
:func:`job_threads` and :func:`bar_position` serve every app of the sweeper.
"""
from __future__ import annotations

import errno
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from omegaconf import OmegaConf

from ssr.core import files
from ssr.core.config import EnvCfg, Profile
from ssr.harness.sweeper import JobFailed
from ssr.records.schema import RunLayout

if TYPE_CHECKING:  # imported late: `python -m ssr.sweep --help` and the checks before launch stay light
    from ssr.harness.runs import RecordState
    from ssr.methods.options import MethodOptions
    from ssr.methods.protocol import Policy


@dataclass
class Job:
    """One (method, fold, policy_seed) job, checked (``ssr.sweep.resolve``). options: the method's
    options dataclass (``ssr.methods.method_options``)."""

    method: str
    options: MethodOptions
    fold: str
    policy_seed: int
    profile: Profile
    env: EnvCfg
    trials: range
    out: Path
    overwrite: str | None
    threads: int
    progress_bar: bool
    video: str | None
    view: str | None
    target: str | None = None   # the method yaml's _target_ (a method from outside the project)

    @property
    def label(self) -> str:
        return RunLayout(self.method, self.fold, self.policy_seed, self.env.name).folder.as_posix()

    def wants_video(self, trial: int) -> bool:
        """Whether ``video=`` asks for this trial's video (the first N of the range)."""
        from ssr.harness.hooks import parse_video

        n = parse_video(self.video)
        return bool(n) and trial - self.trials.start < n


@dataclass
class TrialPlan:
    """One trial of a job. rel: the record's path relative to OUT (the index's ``path``); ident:
    the identity fields its summary must have; inputs and fingerprint: what decides the trial and
    its sha256; state: the record found when the job was planned."""

    trial: int
    path: Path
    rel: str
    ident: dict
    inputs: dict
    fingerprint: str
    state: RecordState

    @property
    def config(self) -> str:
        """sha256 of the inputs without the trial index and scene seed: one value per config."""
        from ssr.harness.fingerprint import config_fingerprint

        return config_fingerprint(self.inputs)


def _say(text: str) -> None:
    """A line on stderr that does not break the progress bars."""
    from tqdm import tqdm

    tqdm.write(text, file=sys.stderr)


# --------------------------------------------------------------------------------- the steps


def option_files(options: MethodOptions) -> dict[str, str]:
    """{``options.<key>`` or ``options.<key>[i]``: sha256} of every option value that names an
    existing file (a str, or a list of str): what a method loads from a path decides its trials."""
    from ssr.core.checkpoints import sha256_file

    out = {}
    for key, value in asdict(options).items():
        items = [(f"options.{key}", value)] if not isinstance(value, (list, tuple)) else \
            [(f"options.{key}[{i}]", v) for i, v in enumerate(value)]
        for name, v in items:
            if isinstance(v, str) and v and Path(v).is_file():
                out[name] = sha256_file(v)
    return out


def plan(job: Job, policy: Policy) -> list[TrialPlan]:
    """Every trial of ``job.trials`` with its path, identity, fingerprint and record state."""
    from ssr.harness.fingerprint import fingerprint, trial_inputs
    from ssr.harness.runs import inspect
    from ssr.harness.trial import trial_path, trial_seed

    common = dict(method=job.method, options=asdict(job.options), policy_seed=job.policy_seed,
                  profile=asdict(job.profile), env=asdict(job.env), fold=job.fold,
                  checkpoints=dict(policy.checkpoint_hashes), demos=dict(policy.demo_hashes),
                  target=job.target, files=option_files(job.options))
    trials = []
    for t in job.trials:
        inputs = trial_inputs(**common, trial=t, trial_seed=trial_seed(job.profile, job.fold, t))
        path = trial_path(job.out, job.method, job.fold, t, job.env.name, job.policy_seed)
        ident = {"method": job.method, "fold": job.fold, "env": job.env.name, "trial": t,
                 "policy_seed": job.policy_seed}
        fp = fingerprint(inputs)
        trials.append(TrialPlan(t, path, path.relative_to(job.out).as_posix(), ident, inputs, fp,
                                inspect(path, ident, fp)))
    return trials


def reconcile(job: Job, trials: list[TrialPlan]) -> dict[int, dict]:
    """Check the planned trials against OUT and repair what complete trials need (module
    docstring); returns the complete trials' summaries by trial index."""
    from ssr.harness import hooks
    from ssr.harness.claims import clear_if_stale
    from ssr.harness.fingerprint import diff
    from ssr.harness.runs import sync_index
    from ssr.records import RecordError, read_trial_metadata

    changed = [tp for tp in trials if tp.state.kind == "changed"]
    if changed and job.overwrite != "changed":
        first = changed[0]
        try:
            old = read_trial_metadata(first.path).get("fingerprint", {}).get("inputs")
        except RecordError:
            old = None
        raise JobFailed(f"{len(changed)} of {len(trials)} trials in {first.path.parent} were made with other "
                        f"inputs ({first.rel}: {diff(old, first.inputs)}); use a new out= to keep both, or "
                        "overwrite=changed to redo them")
    complete = [tp for tp in trials if tp.state.kind == "done"]
    for tp in complete:
        clear_if_stale(tp.path, job.out)  # a claim left by a process killed after the record was complete
    why = sync_index(job.out, {tp.rel: tp.state.summary for tp in complete})
    if why:
        _say(f"{job.label}: rewrote {job.out}/index.jsonl from the records ({why})")
    for tp in complete:
        if job.wants_video(tp.trial) and not hooks.video_path(tp.path).exists():
            hooks.write_video(tp.path, job.video)
    return {tp.trial: tp.state.summary for tp in complete}


CELL_INPUTS = ".inputs.json"
FOLDER_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)   # one line, not a bug


def claim_cell(job: Job, tp: TrialPlan) -> None:
    """Make ``<cell>/.inputs.json`` (the cell: one method, fold, policy seed and env folder) name
    this job's config, created exclusively, so one cell never holds trials of two configs
    whatever the timing of concurrent sweeps (issue 23, K3): a cell that names another config
    stops the job, unless ``overwrite=changed`` (which re-points it before redoing the trials)."""
    from ssr.harness.fingerprint import diff

    marker = tp.path.parent / CELL_INPUTS
    mine = {"config": tp.config, "inputs": {k: v for k, v in tp.inputs.items() if k not in ("trial", "trial_seed")}}
    text = json.dumps(mine, sort_keys=True, indent=1) + "\n"
    marker.parent.mkdir(parents=True, exist_ok=True)
    if marker.is_symlink():
        raise JobFailed(f"{marker} is a symlink; refusing to follow it: remove it and resume")
    try:
        fd = os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    except FileExistsError:
        try:
            theirs = json.loads(marker.read_text())
        except (OSError, ValueError):
            theirs = {}
        if theirs.get("config") == tp.config:
            return
        if job.overwrite != "changed":
            what = diff(theirs.get("inputs"), mine["inputs"])
            raise JobFailed(f"{marker.parent} holds trials of other inputs ({what}); give each set of inputs "
                            "its own out= (or redo them with overwrite=changed)")
        files.write_text(marker, text)   # atomic: a reader sees one config or the other
        return
    with os.fdopen(fd, "w") as f:
        f.write(text)


def execute(job: Job, policy: Policy, trials: list[TrialPlan], done: dict[int, dict]) -> dict:
    """Run every trial that was not complete when planned (module docstring), adding each finished
    one to ``done``; returns the job's counts (:func:`run`)."""
    from tqdm import tqdm

    from ssr.harness import hooks
    from ssr.harness.claims import holder, try_claim
    from ssr.harness.runs import inspect, quarantine, row_of, sync_index, upsert_row
    from ssr.harness.trial import run_trial

    pending = [tp for tp in trials if tp.state.kind != "done"]
    stats = {"ran": 0, "busy": 0, "damaged": 0, "redone": 0}
    if pending:
        claim_cell(job, pending[0])
    if not pending:
        _say(f"{job.label}: all {len(trials)} trials complete in {job.out}, nothing to do")
    method = {"name": job.method, "options": asdict(job.options), **({"_target_": job.target} if job.target else {})}
    resolved = {"method": method, "policy_seed": job.policy_seed,
                "profile": asdict(job.profile), "env": asdict(job.env), "fold": job.fold}
    wins = sum(bool(s["success"]) for s in done.values())
    # disable=None: a bar only on a terminal (no escape codes in logs); none for a job with nothing to do
    bar = tqdm(pending, desc=job.label, unit="trial", disable=None if job.progress_bar and pending else True,
               position=bar_position(), dynamic_ncols=True)
    busy_by = set()
    for tp in bar:
        claim = try_claim(tp.path, job.out)
        if claim is None:
            stats["busy"] += 1
            busy_by.add(holder(tp.path))
            continue
        with claim:
            state = inspect(tp.path, tp.ident, tp.fingerprint)  # again, now that this process holds the trial
            if state.kind == "done":
                done[tp.trial] = state.summary
                wins += bool(state.summary["success"])
                continue
            if state.kind == "damaged":
                dest = quarantine(job.out, tp.path, state.detail)
                stats["damaged"] += 1
                _say(f"{job.label}: {tp.rel} was damaged ({state.detail}); moved to {dest.relative_to(job.out)}, "
                     "redoing it")
            if state.kind == "changed" and job.overwrite != "changed":
                # another sweep with other inputs wrote it after this job planned (issue 23, K3)
                raise JobFailed(f"{tp.rel} in {job.out} was just written by another sweep with other inputs; "
                                "give each set of inputs its own out= (or redo it with overwrite=changed)")
            stats["redone"] += state.kind == "changed"
            tmp = tp.path.with_name(tp.path.name + ".tmp")
            if tmp.is_symlink():
                raise JobFailed(f"{tmp} is a symlink (to {os.readlink(tmp)}); refusing to write a record "
                                "through it: remove it and resume")
            row = run_trial(job.method, policy, job.fold, tp.trial, job.profile, job.env, tp.path, resolved,
                            policy_seed=job.policy_seed,
                            fingerprint={"sha256": tp.fingerprint, "inputs": tp.inputs, "config": tp.config})
            upsert_row(job.out, row_of(row, tp.rel))
        done[tp.trial] = row
        stats["ran"] += 1
        wins += bool(row["success"])
        bar.set_postfix(success=f"{wins}/{len(done)}", last=row["end_reason"])
        if job.wants_video(tp.trial):
            hooks.write_video(tp.path, job.video)
        if job.view:
            hooks.stream(tp.path)
    bar.close()
    if busy_by:
        _say(f"{job.label}: {stats['busy']} trial(s) were in progress in another sweep ({', '.join(sorted(busy_by))}); "
             "they are not counted here")
    sync_index(job.out)
    _point_latest(job.out)
    return {"label": job.label, "method": job.method, "fold": job.fold, "policy_seed": job.policy_seed,
            "env": job.env.name, "out": str(job.out), "trials": len(trials), "complete": len(done),
            "successes": sum(bool(s["success"]) for s in done.values()), "skipped": len(trials) - len(pending), **stats}


def run(job: Job) -> dict:
    """Build the job's policy, then plan, reconcile and execute. Returns a picklable dict (label,
    method, fold, policy_seed, env, out, trials, complete, successes, ran, skipped, busy, damaged,
    redone); raises JobFailed (one line: the sweeper lists it at the end)."""
    from ssr.core.checkpoints import CheckpointError
    from ssr.harness.hooks import HookError
    from ssr.records import RecordError
    from ssr.records.demos import DemoError

    t0 = time.monotonic()
    try:
        return {**_run(job), "wall_s": round(time.monotonic() - t0, 1)}
    except JobFailed as e:
        message = str(e)
    except (CheckpointError, DemoError, RecordError, HookError) as e:
        message = str(e).splitlines()[0]
    except OSError as e:
        if e.errno not in FOLDER_ERRNOS:
            raise
        message = (f"cannot write in {job.out} ({e.strerror}: {e.filename}); free space or give an out= you can "
                   "write, then resume: finished trials are kept")
    raise JobFailed(message)


def _run(job: Job) -> dict:
    import torch

    from ssr.methods import build_method

    torch.set_num_threads(job_threads(job.threads))
    policy = build_method(job.method, job.fold, job.profile, job.env, policy_seed=job.policy_seed,
                          target=job.target, **asdict(job.options))
    trials = plan(job, policy)
    done = reconcile(job, trials)
    return execute(job, policy, trials, done)


def _point_latest(out: Path) -> None:
    """runs/latest -> the sweep's output (what ``analysis/tables.py`` reads by default)."""
    latest = out.parent / "latest"
    if out.parent.name != "runs" or (latest.exists() and not latest.is_symlink()):
        return
    tmp = out.parent / f".latest.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(out.name)
    os.replace(tmp, latest)  # atomic, so parallel jobs cannot collide


# ------------------------------------------------------------------ threads and progress bars


def job_threads(requested: int) -> int:
    """Torch threads for this job: ``requested`` when > 0; 0 = auto: ``SLURM_CPUS_PER_TASK``, else
    the launcher's ``cpus_per_task`` (submitit), else the CPUs this process may run on (affinity)
    divided by the launcher's parallel jobs (joblib ``n_jobs``)."""
    if requested > 0:
        return requested
    slurm = os.environ.get("SLURM_CPUS_PER_TASK", "")
    if slurm.isdigit() and int(slurm) > 0:
        return int(slurm)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    launcher = _launcher_cfg()
    per_task = launcher.get("cpus_per_task")
    if isinstance(per_task, int) and per_task > 0:
        return min(per_task, cpus)
    n_jobs = launcher.get("n_jobs") or 1
    n_jobs = cpus if n_jobs < 0 else n_jobs
    return max(1, cpus // max(1, n_jobs))


def _launcher_cfg() -> dict:
    try:
        from hydra.core.hydra_config import HydraConfig

        return OmegaConf.to_container(HydraConfig.get().launcher, resolve=True)
    except Exception:  # not under Hydra (tests call run_job directly)
        return {}


def bar_position() -> int:
    """tqdm line for this job: its index among the launcher's parallel jobs, else 0."""
    try:
        from hydra.core.hydra_config import HydraConfig

        n_jobs = int(_launcher_cfg().get("n_jobs") or 1)
        return int(HydraConfig.get().job.num) % n_jobs if n_jobs > 1 else 0
    except Exception:
        return 0
