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

This module is the entry point: the config schema, :func:`resolve` (one job's config, checked and
typed, ``method.options`` included), the sweeper's hooks (:data:`APP`) and :func:`cli`. The job
loop is ``ssr.harness.jobs``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from ssr.core.config import TASKS, EnvCfg, Profile, validate_env
from ssr.harness.jobs import Job, bar_position, job_threads  # noqa: F401 (re-exported)
from ssr.harness.sweeper import (  # noqa: F401 (re-exported)
    App,
    BadInput,
    JobFailed,
    check_group_names,
    check_profile,
    choices,
    default_choice,
    die_with_parent,
    group_values,
    hydra_app,
    nonempty_dirs,
    searchpath_of,
    typed,
    writable_dir,
)
from ssr.records.schema import RunLayout

SEED_RANGES = ("seed_base", "val_seed_base", "demo_seed_base")


@dataclass
class MethodCfg:
    name: str = MISSING
    options: dict[str, Any] = field(default_factory=dict)
    _target_: Optional[str] = None   # a method from outside the project: its builder (ssr.methods.lookup)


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


def _store_entry_point_methods() -> None:
    """``method=<name>`` for every installed package's ``ssr.methods`` entry point that has no yaml
    here: its options are the dataclass's defaults, typed when a job is resolved."""
    from ssr.methods.lookup import entry_point_methods

    have = set(choices("method"))
    for name in entry_point_methods():
        if name not in have and name != "all":
            ConfigStore.instance().store(group="method", name=name, node={"name": name, "options": {}})


_store_entry_point_methods()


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


def _legacy_records(out: Path, method: str, fold: str, env: str) -> Path | None:
    """A record in the layout before policy seeds (OUT/<method>/<fold>/[<env>/]trial_NNN.mcap)."""
    old = out / method / fold / ("" if env == "sim" else env)
    return next(iter(sorted(old.glob("trial_*.mcap"))), None)


def resolve(cfg: DictConfig) -> Job:
    """Check one job's composed config and return it typed; BadInput names what is wrong."""
    from ssr.harness import hooks
    from ssr.harness.trial import MAX_TRIALS
    from ssr.methods import method_options
    from ssr.methods.lookup import MethodError
    from ssr.methods.options import OptionsError

    schema: SweepCfg = typed(cfg, SweepCfg, "python -m ssr.sweep")
    check_group_names(cfg, "profile", "env")
    method, fold = schema.method.name, schema.fold
    if method == "all" or fold == "all":
        raise BadInput("method=all / fold=all reached a job: "
                       "run it through `python -m ssr.sweep` (its sweeper expands all)")
    if fold not in TASKS:
        raise BadInput(f"unknown fold {fold!r}; valid: {', '.join(TASKS)}, all")
    try:
        options = method_options(method, schema.method.options, schema.method._target_)
    except (MethodError, OptionsError) as e:
        raise BadInput(str(e)) from None
    check_profile(schema.profile)
    try:
        validate_env(schema.env)
    except ValueError as e:
        raise BadInput(str(e)) from None
    _check_seed_ranges(schema.profile)
    n = schema.trials if schema.trials is not None else schema.profile.eval.trials
    if n < 1:
        raise BadInput(f"trials={n}: need at least 1")
    if schema.first_trial < 0:
        raise BadInput(f"first_trial={schema.first_trial}: trial indices start at 0")
    if schema.first_trial + n > MAX_TRIALS:
        raise BadInput(f"first_trial + trials = {schema.first_trial + n} > {MAX_TRIALS}: "
                       f"trial indices are 0..{MAX_TRIALS - 1} "
                       f"(fold f's scenes are seed_base + {MAX_TRIALS} f + trial; "
                       "a larger index would reuse another fold's)")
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
    nonempty_dirs(schema, "out")
    out = Path(schema.out)
    check_out(out)
    legacy = _legacy_records(out, method, fold, schema.env.name)
    if legacy is not None:
        raise BadInput(f"{legacy} is in the layout before policy seeds; move {legacy.parent}/trial_*.mcap into "
                       f"{legacy.parent}/s0/ (seed 0) or use a new out=")
    return Job(method, options, fold, int(schema.policy_seed), schema.profile, schema.env,
               range(schema.first_trial, schema.first_trial + n), out, schema.overwrite, int(schema.threads),
               bool(schema.progress_bar), schema.video, schema.view, schema.method._target_)


def _check_option_keys(overrides: Sequence[str]) -> None:
    """``method.options.K=V`` for a K that a method it reaches lacks: one line naming the valid keys
    (Hydra's composition error would not name them). Values are typed by :func:`resolve`. Methods
    whose yaml names a ``_target_`` are checked by :func:`resolve`, once composed."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from ssr.methods import check_option_keys
    from ssr.methods.lookup import MethodError
    from ssr.methods.options import OptionsError

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    keys = [o.key_or_group.split(".")[2] for o in parsed if o.key_or_group.startswith("method.options.")
            and not o.is_delete()]
    if not keys:
        return
    picks = [o for o in parsed if o.key_or_group == "method" and o.package is None and not o.is_delete()]
    searchpath = searchpath_of(parsed)
    for method in _named(picks[-1]) if picks else [default_choice(APP.config_name, "method")]:
        target = _yaml_target(method, searchpath)
        try:
            check_option_keys(method, keys, target)
        except MethodError as e:
            if target:
                raise BadInput(str(e)) from None
            # else a method only Hydra can find (pkg:// folders) or a typo: resolve() and the group check say
        except OptionsError as e:
            raise BadInput(str(e)) from None


def _yaml_target(method: str, searchpath: Sequence[str]) -> str | None:
    """The ``_target_`` of ``method/<method>.yaml`` in the first ``file://`` folder of
    ``searchpath`` that has one."""
    from omegaconf import OmegaConf

    for entry in searchpath:
        if entry.startswith("file://"):
            path = Path(entry.removeprefix("file://")) / "method" / f"{method}.yaml"
            if path.is_file():
                target = OmegaConf.load(path).get("_target_")
                return str(target) if target else None
    return None


def _named(o) -> list[str]:
    """The method names an override gives (``all`` expanded to the project's; not validated)."""
    from hydra.core.override_parser.types import Glob

    if isinstance(o.value(), Glob):
        return o.value().filter(choices("method"))
    names = [str(v) for v in o.sweep_string_iterator()] if o.is_discrete_sweep() else [str(o.value())]
    return [m for n in names for m in (choices("method") if n == "all" else [n])]


# --------------------------------------------------------------------------------------- a job


def run_job(cfg: DictConfig) -> dict:
    """One (method, fold, policy_seed): run every pending trial of the range (``ssr.harness.jobs.run``,
    which says what it returns); raises BadInput or JobFailed (one line each)."""
    die_with_parent()
    job = resolve(cfg)
    from ssr.harness.jobs import run

    return run(job)


# ------------------------------------------------------------------------ the sweeper's hooks


def _label(cfg: DictConfig) -> str:
    return RunLayout(cfg.method.name, cfg.fold, int(cfg.policy_seed), cfg.env.name).folder.as_posix()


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
        row = (r["method"] + (f" s{r['policy_seed']}" if len(seeds) > 1 else "")
               + ("" if r["env"] == "sim" else f" {r['env']}"))
        k, n = r["successes"], r["complete"]
        text = f"{k}/{n}" + (" [{:.2f}, {:.2f}]".format(*wilson_interval(k, n)) if n else "")
        if n < r["trials"]:
            text += f" ({r['trials'] - n} not complete)"
        cells.setdefault(row, {})[r["fold"]] = text
    folds = [f for f in TASKS if any(f in c for c in cells.values())]
    table = [[row] + [c.get(f, "") for f in folds] for row, c in cells.items()]
    outs = sorted({r["out"] for r in results})
    title = f"successes / complete trials [95% Wilson interval] in {', '.join(outs)}"
    ran = sum(r.get("ran", 0) for r in results)
    busy = sum(r.get("wall_s", 0.0) for r in results)
    tail = (f"{ran} trial(s) run in {len(results)} job(s), {busy:.0f} s of job time. Next: python analysis/tables.py "
            f"{outs[0]} (the tables), or python analysis/report.py {outs[0]} --out {outs[0]}/report (every trial)")
    return title + "\n" + tabulate(table, headers=["method"] + folds, tablefmt="simple") + "\n" + tail


def _interrupted(jobs: Sequence[Job], t0: float) -> str:
    """How many trials finished since t0 (records written) and where they are."""
    from ssr.harness.runs import record_files

    outs = list(dict.fromkeys(j.out for j in jobs))
    n = sum(sum(p.stat().st_mtime >= t0 for p in record_files(out)) for out in outs if out.is_dir())
    return (f"{n} trial(s) finished in this run and are kept in {', '.join(map(str, outs))} "
            "(a trial in flight is redone)")


def _unlearned_at_seed_0(job: list[str]) -> tuple[list[str], str | None]:
    """A job of a method without learned parts at policy_seed k > 0 becomes its policy_seed=0 job."""
    from ssr.methods import UNLEARNED

    method = next((o.split("=", 1)[1] for o in job if o.startswith("method=")), None)
    seeds = [o for o in job if o.split("=", 1)[0].lstrip("+") == "policy_seed"]
    if method not in UNLEARNED or all(o.split("=", 1)[1].strip() == "0" for o in seeds):
        return job, None
    new = [o for o in job if o not in seeds] + ["policy_seed=0"]
    return new, (f"{method} has no learned parts, so policy_seed does not change it: it runs once, "
                 "at policy_seed=0")


# Mean seconds per trial of the committed cpu comparison (results/cpu/index.jsonl, wall_s, one
# thread), by method and fold: only their ratios matter, to start the long jobs of a parallel
# sweep first. A method not listed (one from outside the project) counts as the slowest.
TRIAL_SECONDS = {"oracle": 0.45, "random": 0.45, "spot_q": 1.4, "transporter": 2.4, "ssr_ccd": 6.5,
                 "ssr_l2cd": 5.8, "ssr_ccd_ft": 6.2, "ssr_l2cd_ft": 5.8}
FOLD_WEIGHT = {"stack": 1.0, "row": 1.4, "unstack": 0.5, "vertical_square": 1.5}   # mean over methods, stack = 1


def _expected_cost(job: Job) -> float:
    """A job's expected run time (arbitrary units) for ``ssr.harness.sweeper.longest_first``."""
    per_trial = TRIAL_SECONDS.get(job.method, max(TRIAL_SECONDS.values()))
    return per_trial * FOLD_WEIGHT.get(job.fold, 1.0) * len(job.trials)


APP = App(prog="python -m ssr.sweep", script="ssr-sweep", config_name="sweep",
          groups=("method", "fold", "profile", "env"), expands=("method", "fold"), check=resolve, label=_label,
          summary=summary_table, interrupted=_interrupted, normalize=_unlearned_at_seed_0,
          check_overrides=_check_option_keys, cost=_expected_cost)


main, cli = hydra_app(APP, run_job)   # python -m ssr.sweep, ssr-sweep


if __name__ == "__main__":
    from ssr.sweep import cli as _cli  # run as the module ssr.sweep, not __main__ (one copy of the schema classes)

    _cli()
