"""The Hydra sweeper of this project's apps (``ssr.sweep``, ``ssr.pretrain``, ``ssr.finetune``):
Hydra's basic sweeper, plus what a batch of benchmark or training jobs needs.

- ``all`` expands to every option of the groups the app names (``App.expands``: method and fold
  for the sweep, task for pretraining, fold for fine-tuning); all other sweep syntax is Hydra's:
  ``fold=row,stack``, ``fold=glob(*)``, ``method=choice(oracle,random)``, ``seed=0,1,2`` or
  ``range(3)``. Repeated values run once.
- Before any job starts, every job's config is composed and checked (``App.check``); bad input
  prints one line per distinct problem and exits 2.
- A job that fails (raises :class:`JobFailed` or :class:`BadInput`: one line each; anything else
  is a bug and gets its traceback) does not stop the others. At the end the app's summary
  (``App.summary``, e.g. the sweep's method x fold table) goes to stdout, the failed jobs to
  stderr, and the exit status is 1 if there were any.
- Ctrl-C prints one line: what was kept (``App.interrupted``) and the command that resumes; exit 130.

The app is chosen by its config: ``hydra.sweeper.app: ssr.pretrain:APP`` names an :class:`App`.
:func:`check_command_line` runs before Hydra (each app's ``cli()``): it checks the names given to
the app's groups and composes the config once, so a typo gets one line instead of Hydra's
composition error. It reads the command line; it never changes it.

The sweeper class itself is ``hydra_plugins.ssr_sweeper.SSRSweeper`` (Hydra instantiates plugins
only from that namespace); it is a BasicSweeper whose ``sweep`` is :func:`sweep` here.
"""
from __future__ import annotations

import importlib
import os
import shlex
import sys
import tempfile
import time
import traceback
import typing
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Callable, List, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Glob, Override, ValueType
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException, MissingConfigException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ssr.core.config import CONF_DIR, TASKS, validate_profile

_NO_CHECK = {"-h", "--help", "--hydra-help", "-sc", "--shell-completion", "-i", "--info", "--version"}


class BadInput(ValueError):
    """An argument that cannot work: one line on stderr, exit 2, before any job starts."""


class JobFailed(RuntimeError):
    """A job that could not finish (missing checkpoint, records made with other inputs ...); the
    sweeper lists it at the end and the other jobs still run."""


@dataclass(frozen=True)
class App:
    """The per-app parts of the sweeper (``hydra.sweeper.app`` names one as ``module:attribute``).

    prog: how the app is started (``python -m ssr.pretrain``), for messages and the resume line;
      script: its console script (``ssr-pretrain``), if any. config_name: its primary config in conf/.
    groups: config groups whose option names :func:`check_command_line` checks; expands: those of
      them where ``all`` means every option (``conf/<group>/all.yaml`` shows it unexpanded).
    check(cfg) -> job: one composed job config, checked and typed; raises :class:`BadInput`.
    label(cfg) -> str: a job's name in the failure list.
    summary(results) -> str or None: the closing text (stdout) from the finished jobs' return values.
    interrupted(jobs, t0) -> str: what a Ctrl-C kept, from the checked jobs and the start time (epoch s).
    normalize(job) -> (job, note or None): rewrites one job's overrides before repeated jobs are
      dropped (the sweep runs methods without learned parts at policy_seed=0 only); each distinct
      note is printed once.
    check_overrides(overrides): raises :class:`BadInput` for overrides the app explains better than
      Hydra's composition error would (the sweep: a ``method.options`` key the method lacks, with
      the valid keys); run before composing, on the command line and on every job.
    cost(job) -> float: a checked job's expected run time in any unit. When given and the launcher
      runs jobs in parallel, each batch is started longest first (:func:`longest_first`).
    """

    prog: str
    config_name: str
    groups: tuple[str, ...]
    expands: tuple[str, ...]
    check: Callable[[DictConfig], Any]
    label: Callable[[DictConfig], str]
    summary: Callable[[Sequence[Any]], str | None]
    interrupted: Callable[[Sequence[Any], float], str]
    script: str | None = None
    normalize: Callable[[list[str]], tuple[list[str], str | None]] | None = None
    check_overrides: Callable[[Sequence[str]], None] | None = None
    cost: Callable[[Any], float] | None = None


def check_name(key: str, value: str, valid: Sequence[str], prog: str) -> None:
    """BadInput when a job's ``key`` is ``all`` (only the sweeper expands it) or not in ``valid``."""
    if value == "all":
        raise BadInput(f"{key}=all reached a job: run it through `{prog}` (its sweeper expands all)")
    if value not in valid:
        raise BadInput(f"unknown {key} {value!r}; valid: {', '.join(valid)}, all")


def check_profile(profile) -> None:
    """BadInput naming the profile key whose value is impossible (``ssr.core.config.validate_profile``)."""
    try:
        validate_profile(profile)
    except ValueError as e:
        raise BadInput(f"profile.{e}") from None


def runs_kept(checkpoints: Sequence[Path], resumes: Sequence[Path], t0: float) -> str:
    """For a training app's Ctrl-C line: how many of the runs (their shipped checkpoints, and
    their resume states in the same order) finished, and how many more saved their state, since
    t0 (epoch s)."""
    def since(p: Path) -> bool:
        return p.exists() and p.stat().st_mtime >= t0

    done = [since(c) for c in checkpoints]
    saved = sum(since(r) and not d for r, d in zip(resumes, done))
    return f"{sum(done)} of {len(done)} run(s) finished and {saved} more saved their resume state in this run"


_WATCHED = False


def die_with_parent(poll_s: float = 1.0) -> None:
    """In a launcher's worker process (joblib's loky: a multiprocessing child), exit as soon as
    the parent is gone, so killing a sweep leaves no workers running on (issue 23). Each app's
    job calls it first; in the parent itself (the basic launcher, nohup runs) it does nothing."""
    import multiprocessing
    import threading

    global _WATCHED
    parent = multiprocessing.parent_process()
    if _WATCHED or parent is None:
        return
    _WATCHED = True

    def watch() -> None:
        while os.getppid() == parent.pid:
            time.sleep(poll_s)
        os._exit(1)   # the claims of this worker's trials are stale now and are taken over on resume

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def hydra_app(app: App, run_job: Callable[[DictConfig], Any]) -> tuple[Callable[[], Any], Callable[[], None]]:
    """An app's two entry points: ``main``, Hydra over ``conf/<app.config_name>.yaml`` calling
    ``run_job(cfg)`` once per job, and ``cli``, the command line (``python -m <app>``, console
    scripts): names and keys are checked first (one line, exit 2), then ``main`` runs with the
    command line as given."""
    import hydra

    main = hydra.main(config_path=str(CONF_DIR), config_name=app.config_name, version_base="1.3")(run_job)

    def cli() -> None:
        check_command_line(sys.argv[1:], app)
        main()

    return main, cli


def load_app(spec: str | None) -> App:
    """The :class:`App` named ``module:attribute`` (``hydra.sweeper.app``)."""
    if not spec or ":" not in str(spec):
        fail(f"hydra.sweeper.app={spec!r}: the app's config must name its hooks as module:attribute "
             "(e.g. ssr.pretrain:APP)")
    module, attr = str(spec).split(":", 1)
    app = getattr(importlib.import_module(module), attr, None)
    if not isinstance(app, App):
        fail(f"hydra.sweeper.app={spec}: {module}.{attr} is not an ssr.harness.sweeper.App")
    return app


def fail(message: str, code: int = 2) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


# ------------------------------------------------------------------------ config groups


def choices(group: str, searchpath: Sequence[str] = ()) -> list[str]:
    """The options of a config group, ``all`` left out: this project's ``conf/<group>/*.yaml``,
    the configs stored in Hydra's ConfigStore (a package's ``ssr.methods`` entry points) and, with
    ``searchpath`` (the ``hydra.searchpath`` list, e.g. ``["file:///home/me/conf"]``), the yaml
    files of those folders. Fold and task in task order, method in registry order then sorted,
    else sorted."""
    names = {p.stem for p in (CONF_DIR / group).glob("*.yaml")} | _stored(group)
    if searchpath:
        names |= set(_searchpath_options(group, searchpath))
    names = sorted(names - {"all"})
    if group in ("fold", "task"):
        return [t for t in TASKS if t in names]
    if group == "method":
        from ssr.methods import METHODS

        return [m for m in METHODS if m in names] + [m for m in names if m not in METHODS]
    return names


def _stored(group: str) -> set[str]:
    from hydra.core.config_store import ConfigStore

    try:
        return {n.removesuffix(".yaml") for n in ConfigStore.instance().list(group)}
    except (OSError, KeyError, ValueError):   # ConfigStore raises IOError for a group it lacks
        return set()


def _searchpath_options(group: str, searchpath: Sequence[str]) -> list[str]:
    """Hydra's own listing of ``group`` with ``hydra.searchpath=[...]`` applied."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    override = [f"hydra.searchpath=[{','.join(map(str, searchpath))}]"]
    if GlobalHydra.instance().is_initialized():
        return GlobalHydra.instance().config_loader().get_group_options(group, overrides=override)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return GlobalHydra.instance().config_loader().get_group_options(group, overrides=override)


def searchpath_of(overrides: Sequence[Override]) -> list[str]:
    """The ``hydra.searchpath=[...]`` list of parsed command-line overrides (last one wins)."""
    found: list[str] = []
    for o in overrides:
        if o.key_or_group == "hydra.searchpath" and not o.is_delete():
            value = o.value()
            found = [str(v) for v in value] if isinstance(value, list) else [str(value)]
    return found


def default_choice(config_name: str, group: str) -> str | None:
    """The option of ``group`` that the primary config ``conf/<config_name>.yaml`` picks when the
    command line names none."""
    for entry in OmegaConf.load(CONF_DIR / f"{config_name}.yaml").get("defaults", []):
        if isinstance(entry, DictConfig) and group in entry:
            return str(entry[group])
    return None


def _takes_all(group: str) -> bool:
    return (CONF_DIR / group / "all.yaml").exists()


if not OmegaConf.has_resolver("ssr_choices"):  # for the --help templates in conf/*.yaml
    OmegaConf.register_new_resolver("ssr_choices", lambda g: ",".join(choices(g) + (["all"] if _takes_all(g) else [])))


def group_values(o: Override, expands: Sequence[str] = ("method", "fold"),
                 searchpath: Sequence[str] = ()) -> list[str]:
    """The option names an override of a config group asks for (``all`` expanded where the group
    is one of ``expands``); ``searchpath``: see :func:`choices`."""
    group = o.key_or_group
    valid = choices(group, searchpath)
    takes_all = group in expands
    if o.is_sweep_override():
        if isinstance(o.value(), Glob):
            names = o.value().filter(valid + (["all"] if takes_all else []))
            if not names:
                fail(f"{o.input_line} matches no {group}; valid: {', '.join(valid)}")
        elif o.value_type == ValueType.RANGE_SWEEP:
            fail(f"{o.input_line}: {group} is a choice; give names (a,b), glob(...) or choice(...), not a range")
        elif o.is_discrete_sweep():
            names = [str(v) for v in o.sweep_string_iterator()]
        else:
            fail(f"{o.input_line}: {group} takes names (a,b), glob(...) or choice(...)")
    else:
        names = [str(o.value())]
    out: list[str] = []
    for name in names:
        if name == "all" and takes_all:
            out += valid
        elif name in valid:
            out.append(name)
        else:
            fail(f"unknown {group} {name!r}; valid: {', '.join(valid + (['all'] if takes_all else []))}")
    return list(dict.fromkeys(out))


def _is_choice(o: Override, groups: Sequence[str]) -> bool:
    """An override that picks options of one of ``groups`` (``method=...``, not ``method.name=``)."""
    return o.key_or_group in groups and o.package is None and not o.is_delete()


def one_line(e: BaseException) -> str:
    """Hydra's composition error (several lines, the OmegaConf cause below it) as one line."""
    lines = [x.strip() for x in str(e).splitlines() if x.strip()]
    text = lines[0].rstrip(".") if lines else type(e).__name__
    if isinstance(e, MissingConfigException) and e.options:
        text += f"; available: {', '.join(e.options)}"
    elif len(lines) > 1 and not lines[1].startswith("To append"):
        text += f": {lines[1]}"
    cause = e.__cause__
    if isinstance(cause, OmegaConfBaseException):
        first = str(cause).splitlines()[0].strip() if str(cause).strip() else type(cause).__name__
        if first not in text:
            text += f": {first}"
    return text


def check_command_line(argv: Sequence[str], app: App) -> None:
    """Check the group names on a command line, then compose the config with it as Hydra will
    (module docstring); a problem is one line on stderr and exit 2."""
    if _NO_CHECK & set(argv):
        return
    from hydra._internal.utils import get_args_parser

    args, _ = get_args_parser().parse_known_args(list(argv))
    try:
        overrides = OverridesParser.create().parse_overrides(args.overrides)
    except HydraException:
        return  # Hydra reports syntax errors itself
    searchpath = searchpath_of(overrides)
    for o in overrides:
        if _is_choice(o, app.groups):
            group_values(o, app.expands, searchpath)
    if app.check_overrides is not None:
        try:
            app.check_overrides(list(args.overrides))
        except BadInput as e:
            fail(str(e))
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        try:
            GlobalHydra.instance().config_loader().load_configuration(app.config_name, list(args.overrides),
                                                                      run_mode=RunMode.MULTIRUN)
        except (HydraException, OmegaConfBaseException) as e:
            fail(f"{one_line(e)}; see `{app.prog} --help` for the keys and choices")


# ------------------------------------------------------------------------ typed job configs


def extra_keys(node: Any, schema: type, prefix: str = "") -> list[str]:
    """Keys of ``node`` that the dataclass ``schema`` lacks (``+foo=1`` adds them past struct mode)."""
    hints = typing.get_type_hints(schema)
    names = {f.name for f in fields(schema)}
    out = []
    for key in node:
        if key == "hydra" and not prefix:
            continue
        if key not in names:
            out.append(prefix + str(key))
        elif is_dataclass(hints.get(key)) and isinstance(node[key], DictConfig):
            out += extra_keys(node[key], hints[key], f"{prefix}{key}.")
    return out


def typed(cfg: DictConfig, schema: type, prog: str) -> Any:
    """A composed job config (``hydra`` node dropped) as an instance of the dataclass ``schema``;
    BadInput for keys the schema lacks or values of the wrong type."""
    extra = extra_keys(cfg, schema)
    if extra:
        raise BadInput(f"unknown key(s) {', '.join(extra)}; see `{prog} --help` for the keys")
    plain = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), plain))
    except Exception as e:  # omegaconf validation errors
        raise BadInput(str(e).splitlines()[0]) from None


def check_group_names(cfg: DictConfig, *groups: str) -> None:
    """BadInput when ``<group>.name`` was overridden away from the option chosen for the group
    (``env=sim env.name=bogus`` would label sim's trials "bogus"): a profile's or env's name is
    its config file's. Needs the ``hydra.runtime.choices`` of a launched job (absent: no check)."""
    chosen = OmegaConf.select(cfg, "hydra.runtime.choices") or {}
    for group in groups:
        choice, name = chosen.get(group), OmegaConf.select(cfg, f"{group}.name")
        if choice and name != choice:
            raise BadInput(f"{group}.name={name!r}, but {group}={choice} was chosen: the {group}'s name is its "
                           f"config file's; choose {group}=<name> (conf/{group}/<name>.yaml) instead")


def nonempty_dirs(cfg: Any, *keys: str) -> None:
    """BadInput for a folder key of ``cfg`` given as an empty string (``out=``), which would
    otherwise mean the current folder or the checkout's root."""
    for key in keys:
        value = getattr(cfg, key)
        if value is not None and not str(value).strip():
            raise BadInput(f"{key}= is empty; give a folder (or leave the key out for its default)")


def writable_dir(path: Path, key: str, what: str) -> None:
    """``path`` (given as ``key=``) is, or can be made, a folder this process can write; BadInput otherwise."""
    if path.exists() and not path.is_dir():
        raise BadInput(f"{key}={path} is a file, not a folder; give a folder for {what}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(prefix=".write-test-", dir=path):
            pass
    except OSError as e:
        raise BadInput(f"{key}={path} cannot be written ({e.strerror or e}); give a folder you can write to") from None


# ------------------------------------------------------------------------ the sweep of jobs


def job_list(arguments: Sequence[str], app: App, max_batch_size: int | None = None,
             searchpath: Sequence[str] = ()) -> list[list[list[str]]]:
    """Batches of jobs (each job a list of overrides) for a command line's overrides: ``all``
    expanded (over ``searchpath`` too, see :func:`choices`), Hydra's cartesian product, repeated
    jobs dropped."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    parser = OverridesParser.create()
    expanded = []
    for o in parser.parse_overrides(list(arguments)):
        if _is_choice(o, app.groups) and o.key_or_group in app.expands:
            expanded.append(f"{o.get_key_element()}={','.join(group_values(o, app.expands, searchpath))}")
        else:
            expanded.append(o.input_line)
    batches = BasicSweeper.split_arguments(parser.parse_overrides(expanded), max_batch_size)
    if app.normalize is not None:
        notes: dict[str, None] = {}
        batches = [[_normalized(app, j, notes) for j in b] for b in batches]
        for n in notes:
            print(f"note: {n}", file=sys.stderr)
    seen: set[tuple] = set()
    return [[j for j in b if not (tuple(j) in seen or seen.add(tuple(j)))] for b in batches]


def _normalized(app: App, job: list[str], notes: dict[str, None]) -> list[str]:
    job, note = app.normalize(list(job))
    if note:
        notes.setdefault(note, None)
    return job


def _label(r: JobReturn, app: App) -> str:
    try:
        return app.label(r.cfg)
    except Exception:
        return " ".join(r.overrides or [])


def _message(e: BaseException) -> str:
    if isinstance(e, (BadInput, JobFailed)):
        return str(e)
    return f"{type(e).__name__}: {e} (a bug? the traceback is above)"


def resume_command(app: App) -> str:
    prog = app.script if app.script and Path(sys.argv[0]).name == app.script else app.prog
    return " ".join([prog, *map(shlex.quote, sys.argv[1:])])


def _check_jobs(sweeper: Any, app: App, jobs: Sequence[Sequence[str]]) -> list:
    """Compose and check every job before any starts; exit 2 with one line per distinct problem."""
    problems, checked = {}, []
    for overrides in jobs:
        try:
            if app.check_overrides is not None:
                app.check_overrides(list(overrides))
            cfg = sweeper.hydra_context.config_loader.load_sweep_config(sweeper.config, list(overrides))
            checked.append(app.check(cfg))
        except BadInput as e:
            problems.setdefault(str(e), None)
        except (HydraException, OmegaConfBaseException) as e:
            problems.setdefault(f"{one_line(e)}; see `{app.prog} --help` for the keys and choices", None)
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise SystemExit(2)
    return checked


def _check_n_jobs(n_jobs: Any) -> None:
    """joblib's ``n_jobs``: 1 or more workers, or -1 .. -CPUs (all CPUs but |n| - 1)."""
    if n_jobs is None:
        return
    cpus = os.cpu_count() or 1
    if not isinstance(n_jobs, int) or n_jobs == 0 or n_jobs < -cpus:
        fail(f"hydra.launcher.n_jobs={n_jobs}: give 1 or more parallel jobs, or -1 (all {cpus} CPUs) .. -{cpus}")


def longest_first(batches: Sequence[Sequence[list[str]]], checked: Sequence[Any],
                  cost: Callable[[Any], float]) -> list[list[list[str]]]:
    """Each batch's jobs by descending ``cost`` of their checked form (``checked`` lists the jobs of
    every batch in order), ties in their given order. With jobs of unequal length on a few workers,
    starting the long ones first leaves a short tail instead of one long job running alone."""
    out, k = [], 0
    for batch in batches:
        costs = [cost(job) for job in checked[k:k + len(batch)]]
        order = sorted(range(len(batch)), key=lambda i: -costs[i])
        out.append([batch[i] for i in order])
        k += len(batch)
    return out


def parallel(n_jobs: int | None) -> bool:
    """Whether a launcher with this (checked) ``hydra.launcher.n_jobs`` runs jobs side by side; None:
    a launcher without workers. Negative values count back from every CPU, as joblib's do."""
    if n_jobs is None:
        return False
    return (n_jobs if n_jobs > 0 else (os.cpu_count() or 1) + 1 + n_jobs) > 1


def sweep(sweeper: Any, arguments: List[str]) -> Any:
    """``SSRSweeper.sweep`` (hydra_plugins/ssr_sweeper): ``sweeper`` is a configured BasicSweeper
    with ``app`` set (its ``hydra.sweeper.app``)."""
    app = load_app(sweeper.app)
    n_jobs = OmegaConf.select(sweeper.config, "hydra.launcher.n_jobs")
    _check_n_jobs(n_jobs)
    searchpath = [str(p) for p in (OmegaConf.select(sweeper.config, "hydra.searchpath") or [])]
    batches = job_list(sweeper._parse_config() + list(arguments), app, sweeper.max_batch_size, searchpath)
    checked = _check_jobs(sweeper, app, [j for b in batches for j in b])
    if app.cost is not None and parallel(n_jobs):
        batches = longest_first(batches, checked, app.cost)
    sweep_dir = Path(sweeper.config.hydra.sweep.dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(sweeper.config, sweep_dir / "multirun.yaml")
    t0, returns, idx = time.time(), [], 0
    try:
        for batch in batches:
            if batch:
                returns.append(sweeper.launcher.launch(batch, initial_job_idx=idx))
                idx += len(batch)
    except KeyboardInterrupt:
        print(f"\ninterrupted: {app.interrupted(checked, t0)}; resume with: {resume_command(app)}", file=sys.stderr)
        raise SystemExit(130) from None
    report([r for rs in returns for r in rs], app)
    return returns


def report(results: Sequence[JobReturn], app: App) -> None:
    """Print the app's summary (stdout) and the failures (stderr); exit 1 on any failure."""
    ok = [r._return_value for r in results if r.status == JobStatus.COMPLETED]
    bad = [(r, r._return_value) for r in results if r.status != JobStatus.COMPLETED]
    for r, e in bad:
        if isinstance(e, BaseException) and _message(e).endswith("traceback is above)"):
            print(f"--- {_label(r, app)}:", file=sys.stderr)
            traceback.print_exception(e, file=sys.stderr)
    text = app.summary(ok) if ok else None
    if text:
        sys.stderr.flush()
        print(text, flush=True)
    lines = [f"{_label(r, app)}: {_message(e) if isinstance(e, BaseException) else e}" for r, e in bad]
    if len(results) == 1 and lines:
        print(f"error: {lines[0]}", file=sys.stderr)
    elif lines:
        print(f"{len(bad)} of {len(results)} jobs failed (the others ran to the end):", file=sys.stderr)
        print("\n".join(f"  {line}" for line in lines), file=sys.stderr)
    if lines:
        raise SystemExit(1)
