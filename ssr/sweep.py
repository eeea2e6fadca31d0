"""The comparison: methods x folds x policy seeds x trials, as a Hydra multirun (no ``-m`` needed).

    python -m ssr.sweep method=ssr_ccd fold=all                       # or: ssr-sweep method=ssr_ccd fold=all
    python -m ssr.sweep method=all fold=all policy_seed=0,1,2 trials=10 profile=smoke out=/tmp/sweep
    python -m ssr.sweep method=ssr_ccd fold=all env=shifted              # Table 5 (sim-to-real proxy)
    python -m ssr.sweep method=all fold=all hydra/launcher=joblib hydra.launcher.n_jobs=2

Each job is one (method, fold, policy_seed). Trials go to
``OUT/<method>/<fold>/s<policy_seed>/trial_NNN.mcap`` (``.../s<k>/<env>/...`` off the nominal sim;
OUT defaults to ``runs/<profile>``), each trial's summary row to ``OUT/index.jsonl`` (see
``ssr.harness.runs``). A resume redoes only what is not complete and identical: every trial has a
fingerprint (``ssr.harness.fingerprint``); matching complete trials are skipped, damaged records are moved
to ``OUT/.damaged/`` and redone, and records made with other inputs stop the job unless
``overwrite=changed``. Per-trial claims (``ssr.harness.claims``) let several sweeps share one OUT.
``ssr.harness.sweeper`` expands ``all``, checks every job before any starts, and ends with a table.
"""
from __future__ import annotations

import functools
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from ssr.core.config import CONF_DIR, TASKS, EnvCfg, Profile, validate_profile
from ssr.harness.sweeper import App, BadInput, JobFailed, choices, typed, writable_dir  # noqa: F401 (re-exported)

SEED_RANGES = ("seed_base", "val_seed_base", "demo_seed_base")


@dataclass
class MethodCfg:
    name: str = MISSING
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class SweepCfg:
    method: MethodCfg = field(default_factory=MethodCfg)
    profile: Profile = field(default_factory=Profile)
    env: EnvCfg = field(default_factory=EnvCfg)
    fold: str = "stack"
    policy_seed: int = 0
    trials: Optional[int] = None
    first_trial: int = 0
    out: str = "runs/cpu"
    overwrite: Optional[str] = None
    threads: int = 1
    progress_bar: bool = True
    video: Optional[str] = None
    view: Optional[str] = None


ConfigStore.instance().store(name="sweep_schema", node=SweepCfg)


@dataclass
class Job:
    """One (method, fold, policy_seed) job, checked (:func:`resolve`)."""

    method: str
    options: dict
    fold: str
    policy_seed: int
    profile: Profile
    env: EnvCfg
    trials: range
    out: Path
    overwrite: Optional[str]
    threads: int
    progress_bar: bool
    video: Optional[str]
    view: Optional[str]

    @property
    def label(self) -> str:
        return f"{self.method}/{self.fold}/s{self.policy_seed}" + ("" if self.env.name == "sim" else f"/{self.env.name}")


# ------------------------------------------------------------------------------------ checks


def check_out(out: Path) -> None:
    """``out`` is (or can be made) a folder this process can write; BadInput otherwise."""
    writable_dir(out, "out", "the records")


def _check_seed_ranges(profile: Profile) -> None:
    """Test scenes, validation scenes and demo scenes each use seed_base + 1000 * fold + [0, 1000)."""
    from ssr.harness.trial import MAX_TRIALS

    span = MAX_TRIALS * len(TASKS)
    starts = {k: int(getattr(profile.eval, k)) for k in SEED_RANGES}
    for i, a in enumerate(SEED_RANGES):
        for b in SEED_RANGES[i + 1:]:
            if abs(starts[a] - starts[b]) < span:
                raise BadInput(f"profile.eval.{a}={starts[a]} and profile.eval.{b}={starts[b]} are closer than {span}: "
                               "test, validation and demo scenes would share seeds")


def _legacy_records(out: Path, method: str, fold: str, env: str) -> Optional[Path]:
    """A record in the layout before policy seeds (OUT/<method>/<fold>/[<env>/]trial_NNN.mcap)."""
    old = out / method / fold / ("" if env == "sim" else env)
    return next(iter(sorted(old.glob("trial_*.mcap"))), None)


def resolve(cfg: DictConfig) -> Job:
    """Check one job's composed config and return it typed; BadInput names what is wrong."""
    from ssr.harness import hooks
    from ssr.methods import METHODS
    from ssr.harness.trial import MAX_TRIALS

    schema: SweepCfg = typed(cfg, SweepCfg, "python -m ssr.sweep")
    method, fold = schema.method.name, schema.fold
    if method == "all" or fold == "all":
        raise BadInput("method=all / fold=all reached a job: run it through `python -m ssr.sweep` (its sweeper expands all)")
    if method not in METHODS:
        raise BadInput(f"unknown method {method!r}; valid: {', '.join(METHODS)}, all")
    if fold not in TASKS:
        raise BadInput(f"unknown fold {fold!r}; valid: {', '.join(TASKS)}, all")
    try:
        validate_profile(schema.profile)
    except ValueError as e:
        raise BadInput(f"profile.{e}") from None
    _check_seed_ranges(schema.profile)
    n = schema.trials if schema.trials is not None else schema.profile.eval.trials
    if n < 1:
        raise BadInput(f"trials={n}: need at least 1")
    if schema.first_trial < 0:
        raise BadInput(f"first_trial={schema.first_trial}: trial indices start at 0")
    if schema.first_trial + n > MAX_TRIALS:
        raise BadInput(f"first_trial + trials = {schema.first_trial + n} > {MAX_TRIALS}: trial indices are 0..{MAX_TRIALS - 1} "
                       f"(fold f's scenes are seed_base + {MAX_TRIALS} f + trial; a larger index would reuse another fold's)")
    if schema.policy_seed < 0:
        raise BadInput(f"policy_seed={schema.policy_seed}: training seeds are >= 0")
    if schema.threads < 0:
        raise BadInput(f"threads={schema.threads}: give 1 or more torch threads per job, or 0 for auto")
    if schema.overwrite not in (None, "changed"):
        raise BadInput(f"overwrite={schema.overwrite!r}: the only value is overwrite=changed (redo trials made "
                       "with other inputs); leave it out to stop on them")
    try:
        hooks.check_available(schema.video, schema.view)
    except hooks.HookError as e:
        raise BadInput(str(e)) from None
    out = Path(schema.out)
    check_out(out)
    legacy = _legacy_records(out, method, fold, schema.env.name)
    if legacy is not None:
        raise BadInput(f"{legacy} is in the layout before policy seeds; move {legacy.parent}/trial_*.mcap into "
                       f"{legacy.parent}/s0/ (seed 0) or use a new out=")
    return Job(method, dict(schema.method.options), fold, int(schema.policy_seed), schema.profile, schema.env,
               range(schema.first_trial, schema.first_trial + n), out, schema.overwrite, int(schema.threads),
               bool(schema.progress_bar), schema.video, schema.view)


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


# --------------------------------------------------------------------------------------- a job


def run_job(cfg: DictConfig) -> dict:
    """One (method, fold, policy_seed): run every pending trial of the range. Returns a picklable
    dict (label, method, fold, policy_seed, env, out, trials, complete, successes, ran, skipped,
    busy, damaged, redone); raises BadInput or JobFailed (one line each)."""
    job = resolve(cfg)
    from ssr.core.checkpoints import CheckpointError
    from ssr.records.demos import DemoError
    from ssr.harness.hooks import HookError
    from ssr.records import RecordError

    try:
        return _run(job)
    except JobFailed as e:
        message = str(e)
    except (CheckpointError, DemoError, RecordError, HookError) as e:
        message = str(e).splitlines()[0]
    raise JobFailed(message)  # the sweeper lists it at the end


def _run(job: Job) -> dict:
    import torch
    from tqdm import tqdm

    from ssr.harness import hooks
    from ssr.harness.claims import clear_if_stale, holder, try_claim
    from ssr.harness.fingerprint import diff, fingerprint, trial_inputs
    from ssr.methods import build_method
    from ssr.records import RecordError, read_trial_metadata
    from ssr.harness.runs import inspect, quarantine, row_of, sync_index, upsert_row
    from ssr.harness.trial import checkpoint_hashes, demo_hashes, run_trial, trial_path, trial_seed

    torch.set_num_threads(job_threads(job.threads))
    say = functools.partial(tqdm.write, file=sys.stderr)
    try:
        policy = build_method(job.method, job.fold, job.profile, job.env, policy_seed=job.policy_seed, **job.options)
    except TypeError as e:  # an unknown method option
        raise JobFailed(f"bad method.options for {job.method}: {e}") from None
    common = dict(method=job.method, options=job.options, policy_seed=job.policy_seed, profile=asdict(job.profile),
                  env=asdict(job.env), fold=job.fold, checkpoints=checkpoint_hashes(policy), demos=demo_hashes(policy))
    plan = []
    for t in job.trials:
        inputs = trial_inputs(**common, trial=t, trial_seed=trial_seed(job.profile, job.fold, t))
        path = trial_path(job.out, job.method, job.fold, t, job.env.name, job.policy_seed)
        ident = {"method": job.method, "fold": job.fold, "env": job.env.name, "trial": t, "policy_seed": job.policy_seed}
        fp = fingerprint(inputs)
        plan.append((t, path, ident, inputs, fp, inspect(path, ident, fp)))
    rel = {t: path.relative_to(job.out).as_posix() for t, path, *_ in plan}
    changed = [p for p in plan if p[5].kind == "changed"]
    if changed and job.overwrite != "changed":
        try:
            old = read_trial_metadata(changed[0][1]).get("fingerprint", {}).get("inputs")
        except RecordError:
            old = None
        raise JobFailed(f"{len(changed)} of {len(plan)} trials in {changed[0][1].parent} were made with other "
                        f"inputs ({rel[changed[0][0]]}: {diff(old, changed[0][3])}); use a new out= to keep both, or "
                        "overwrite=changed to redo them")
    done = {t: st.summary for t, _, _, _, _, st in plan if st.kind == "done"}
    for t, path, *_ in plan:
        if t in done:
            clear_if_stale(path, job.out)  # a claim left by a process killed after the record was complete
    why = sync_index(job.out, {rel[t]: s for t, s in done.items()})
    if why:
        say(f"{job.label}: rewrote {job.out}/index.jsonl from the records ({why})")
    video_n = hooks.parse_video(job.video)
    for t, path, *_ in plan:
        if t in done and video_n and t - job.trials.start < video_n and not hooks.video_path(path).exists():
            hooks.write_video(path, job.video)
    pending = [p for p in plan if p[5].kind != "done"]
    stats = {"ran": 0, "busy": 0, "damaged": 0, "redone": 0}
    if not pending:
        say(f"{job.label}: all {len(plan)} trials complete in {job.out}, nothing to do")
    resolved = {"method": {"name": job.method, "options": job.options}, "policy_seed": job.policy_seed,
                "profile": asdict(job.profile), "env": asdict(job.env), "fold": job.fold}
    wins = sum(bool(s["success"]) for s in done.values())
    bar = tqdm(pending, desc=job.label, unit="trial", disable=not job.progress_bar, position=bar_position(),
               dynamic_ncols=True)
    busy_by = set()
    for t, path, ident, inputs, fp, _ in bar:
        claim = try_claim(path, job.out)
        if claim is None:
            stats["busy"] += 1
            busy_by.add(holder(path))
            continue
        with claim:
            state = inspect(path, ident, fp)  # again, now that this process holds the trial
            if state.kind == "done":
                done[t] = state.summary
                wins += bool(state.summary["success"])
                continue
            if state.kind == "damaged":
                dest = quarantine(job.out, path, state.detail)
                stats["damaged"] += 1
                say(f"{job.label}: {rel[t]} was damaged ({state.detail}); moved to {dest.relative_to(job.out)}, redoing it")
            stats["redone"] += state.kind == "changed"
            tmp = path.with_name(path.name + ".tmp")
            if tmp.is_symlink():
                raise JobFailed(f"{tmp} is a symlink (to {os.readlink(tmp)}); refusing to write a record "
                                "through it: remove it and resume")
            row = run_trial(job.method, policy, job.fold, t, job.profile, job.env, path, resolved,
                            policy_seed=job.policy_seed, fingerprint={"sha256": fp, "inputs": inputs})
            upsert_row(job.out, row_of(row, rel[t]))
        done[t] = row
        stats["ran"] += 1
        wins += bool(row["success"])
        bar.set_postfix(success=f"{wins}/{len(done)}", last=row["end_reason"])
        if video_n and t - job.trials.start < video_n:
            hooks.write_video(path, job.video)
        if job.view:
            hooks.stream(path)
    bar.close()
    if busy_by:
        say(f"{job.label}: {stats['busy']} trial(s) were in progress in another sweep ({', '.join(sorted(busy_by))}); "
            "they are not counted here")
    sync_index(job.out)
    _point_latest(job.out)
    return {"label": job.label, "method": job.method, "fold": job.fold, "policy_seed": job.policy_seed,
            "env": job.env.name, "out": str(job.out), "trials": len(plan), "complete": len(done),
            "successes": sum(bool(s["success"]) for s in done.values()), "skipped": len(plan) - len(pending), **stats}


def _point_latest(out: Path) -> None:
    """runs/latest -> the sweep's output (what ``analysis/tables.py`` reads by default)."""
    latest = out.parent / "latest"
    if out.parent.name != "runs" or (latest.exists() and not latest.is_symlink()):
        return
    tmp = out.parent / f".latest.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(out.name)
    os.replace(tmp, latest)  # atomic, so parallel jobs cannot collide


# ------------------------------------------------------------------------ the sweeper's hooks


def _label(cfg: DictConfig) -> str:
    return f"{cfg.method.name}/{cfg.fold}/s{cfg.policy_seed}" + ("" if cfg.env.name == "sim" else f"/{cfg.env.name}")


def summary_table(results: Sequence[dict]) -> str:
    """Method x fold: ``successes/complete [lo, hi]`` with 95% Wilson intervals; a row per method,
    policy seed (when more than one) and env (when not sim)."""
    from tabulate import tabulate

    from analysis.metrics import wilson_interval

    results = [r for r in results if isinstance(r, dict)]
    if not results:
        return ""
    seeds = {r["policy_seed"] for r in results}
    cells: dict[str, dict[str, str]] = {}
    for r in results:
        row = r["method"] + (f" s{r['policy_seed']}" if len(seeds) > 1 else "") + ("" if r["env"] == "sim" else f" {r['env']}")
        k, n = r["successes"], r["complete"]
        text = f"{k}/{n}" + (" [{:.2f}, {:.2f}]".format(*wilson_interval(k, n)) if n else "")
        if n < r["trials"]:
            text += f" ({r['trials'] - n} not complete)"
        cells.setdefault(row, {})[r["fold"]] = text
    folds = [f for f in TASKS if any(f in c for c in cells.values())]
    table = [[row] + [c.get(f, "") for f in folds] for row, c in cells.items()]
    outs = sorted({r["out"] for r in results})
    title = f"successes / complete trials [95% Wilson interval] in {', '.join(outs)}"
    return title + "\n" + tabulate(table, headers=["method"] + folds, tablefmt="simple")


def _interrupted(jobs: Sequence[Job], t0: float) -> str:
    """How many trials finished since t0 (records written) and where they are."""
    from ssr.harness.runs import record_files

    outs = list(dict.fromkeys(j.out for j in jobs))
    n = sum(sum(p.stat().st_mtime >= t0 for p in record_files(out)) for out in outs if out.is_dir())
    return (f"{n} trial(s) finished in this run and are kept in {', '.join(map(str, outs))} "
            "(a trial in flight is redone)")


def _unlearned_at_seed_0(job: list[str]) -> tuple[list[str], Optional[str]]:
    """A job of a method without learned parts at policy_seed k > 0 becomes its policy_seed=0 job."""
    from ssr.methods import UNLEARNED

    method = next((o.split("=", 1)[1] for o in job if o.startswith("method=")), None)
    seeds = [o for o in job if o.split("=", 1)[0].lstrip("+") == "policy_seed"]
    if method not in UNLEARNED or all(o.split("=", 1)[1].strip() == "0" for o in seeds):
        return job, None
    new = [o for o in job if o not in seeds] + ["policy_seed=0"]
    return new, (f"{method} has no learned parts, so policy_seed does not change it: it runs once, "
                 "at policy_seed=0")


APP = App(prog="python -m ssr.sweep", script="ssr-sweep", config_name="sweep", groups=("method", "fold", "profile", "env"),
          expands=("method", "fold"), check=resolve, label=_label, summary=summary_table, interrupted=_interrupted,
          normalize=_unlearned_at_seed_0)


@hydra.main(config_path=str(CONF_DIR), config_name="sweep", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return run_job(cfg)


def cli() -> None:
    """Entry point (``python -m ssr.sweep``, ``ssr-sweep``): names and keys are checked first (one
    line, exit 2), then Hydra runs with the command line as given."""
    from ssr.harness.sweeper import check_command_line

    check_command_line(sys.argv[1:], APP)
    main()


if __name__ == "__main__":
    from ssr.sweep import cli as _cli  # run as the module ssr.sweep, not __main__ (one copy of the schema classes)

    _cli()
