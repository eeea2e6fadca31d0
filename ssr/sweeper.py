"""The sweep's Hydra sweeper: Hydra's basic sweeper, plus what a benchmark sweep needs.

- ``method=all`` / ``fold=all`` expand to every method (registry order) / every task; all other
  sweep syntax is Hydra's: ``fold=row,stack``, ``fold=glob(*)``, ``method=choice(oracle,random)``,
  ``policy_seed=0,1,2`` or ``range(3)``. Repeated values run once.
- Before any job starts, every job's config is composed and checked (``ssr.sweep.resolve``);
  bad input prints one line per distinct problem and exits 2.
- A job that fails does not stop the others. At the end the sweep prints one table (method x
  fold: successes / complete trials with 95% Wilson intervals), then lists the failed jobs on
  stderr and exits 1 if there were any.
- Ctrl-C prints one line: how many trials finished and how to resume; exit 130.

:func:`check_command_line` runs before Hydra (``ssr.sweep.cli``) and checks the names given to
method=, fold=, profile= and env=, so a typo gets one line instead of Hydra's composition error.
It reads the command line; it never changes it.

The sweeper class itself is ``hydra_plugins.ssr_sweeper.SSRSweeper`` (Hydra instantiates plugins
only from that namespace); it is a BasicSweeper whose ``sweep`` is :func:`sweep` here.
"""
from __future__ import annotations

import shlex
import sys
import time
import traceback
from pathlib import Path
from typing import Any, List, Optional, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Glob, Override, ValueType
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException
from omegaconf import OmegaConf

from ssr.config import TASKS

GROUPS = ("method", "fold", "profile", "env")
EXPANDS = ("method", "fold")  # groups that take `all`
_NO_CHECK = {"-h", "--help", "--hydra-help", "-sc", "--shell-completion", "-i", "--info", "--version"}


def fail(message: str, code: int = 2) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def group_values(o: Override) -> list[str]:
    """The option names an override of a config group asks for (``all`` expanded)."""
    from ssr.sweep import choices

    group = o.key_or_group
    valid = choices(group)
    if o.is_sweep_override():
        if isinstance(o.value(), Glob):
            names = o.value().filter(valid + (["all"] if group in EXPANDS else []))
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
        if name == "all" and group in EXPANDS:
            out += valid
        elif name in valid:
            out.append(name)
        else:
            fail(f"unknown {group} {name!r}; valid: {', '.join(valid + (['all'] if group in EXPANDS else []))}")
    return list(dict.fromkeys(out))


def _is_choice(o: Override) -> bool:
    """An override that picks options of one of :data:`GROUPS` (``method=...``, not ``method.name=``)."""
    return o.key_or_group in GROUPS and o.package is None and not o.is_delete()


def check_command_line(argv: Sequence[str]) -> None:
    """Check the method/fold/profile/env names on a command line (module docstring)."""
    if _NO_CHECK & set(argv):
        return
    from hydra._internal.utils import get_args_parser

    args, _ = get_args_parser().parse_known_args(list(argv))
    try:
        overrides = OverridesParser.create().parse_overrides(args.overrides)
    except HydraException:
        return  # Hydra reports syntax errors itself
    for o in overrides:
        if _is_choice(o):
            group_values(o)


def _expanded(arguments: Sequence[str], parser: OverridesParser) -> list[str]:
    out = []
    for o in parser.parse_overrides(list(arguments)):
        if _is_choice(o) and o.key_or_group in EXPANDS:
            out.append(f"{o.get_key_element()}={','.join(group_values(o))}")
        else:
            out.append(o.input_line)
    return out


def _label(r: JobReturn) -> str:
    c = r.cfg
    try:
        return f"{c.method.name}/{c.fold}/s{c.policy_seed}" + ("" if c.env.name == "sim" else f"/{c.env.name}")
    except Exception:
        return " ".join(r.overrides or [])


def _message(e: BaseException) -> str:
    from ssr.sweep import BadInput, JobFailed

    if isinstance(e, (BadInput, JobFailed)):
        return str(e)
    return f"{type(e).__name__}: {e} (a bug? the traceback is above)"


def summary_table(results: Sequence[dict], failed: Sequence[str] = ()) -> str:
    """Method x fold: ``successes/complete [lo, hi]`` with 95% Wilson intervals; a row per method,
    policy seed (when more than one) and env (when not sim)."""
    from tabulate import tabulate

    from analysis.metrics import wilson_interval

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


def _finished_since(outs: Sequence[Path], t0: float) -> int:
    from ssr.runs import record_files

    n = 0
    for out in outs:
        if out.is_dir():
            n += sum(p.stat().st_mtime >= t0 for p in record_files(out))
    return n


def resume_command() -> str:
    prog = "ssr-sweep" if Path(sys.argv[0]).name == "ssr-sweep" else "python -m ssr.sweep"
    return " ".join([prog, *map(shlex.quote, sys.argv[1:])])


def _check_jobs(sweeper: Any, jobs: Sequence[Sequence[str]]) -> list[Path]:
    """Compose and check every job before any starts; exit 2 with one line per distinct problem."""
    from ssr.sweep import BadInput, resolve

    problems, outs = {}, []
    for overrides in jobs:
        cfg = sweeper.hydra_context.config_loader.load_sweep_config(sweeper.config, list(overrides))
        try:
            outs.append(resolve(cfg).out)
        except BadInput as e:
            problems.setdefault(str(e), None)
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise SystemExit(2)
    return list(dict.fromkeys(outs))


def sweep(sweeper: Any, arguments: List[str]) -> Any:
    """``SSRSweeper.sweep`` (hydra_plugins/ssr_sweeper): ``sweeper`` is a configured BasicSweeper."""
    parser = OverridesParser.create(config_loader=sweeper.hydra_context.config_loader)
    expanded = _expanded(sweeper._parse_config() + list(arguments), parser)
    batches = sweeper.split_arguments(parser.parse_overrides(expanded), sweeper.max_batch_size)
    seen: set[tuple] = set()
    batches = [[j for j in b if not (tuple(j) in seen or seen.add(tuple(j)))] for b in batches]
    outs = _check_jobs(sweeper, [j for b in batches for j in b])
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
        n = _finished_since(outs, t0)
        print(f"\ninterrupted: {n} trial(s) finished in this run and are kept in {', '.join(map(str, outs))} "
              f"(a trial in flight is redone); resume with: {resume_command()}", file=sys.stderr)
        raise SystemExit(130) from None
    report([r for rs in returns for r in rs])
    return returns


def report(results: Sequence[JobReturn]) -> None:
    """Print the summary table (stdout) and the failures (stderr); exit 1 on any failure."""
    ok = [r._return_value for r in results if r.status == JobStatus.COMPLETED and isinstance(r._return_value, dict)]
    bad = [(r, r._return_value) for r in results if r.status != JobStatus.COMPLETED]
    for r, e in bad:
        if isinstance(e, BaseException) and _message(e).endswith("traceback is above)"):
            print(f"--- {_label(r)}:", file=sys.stderr)
            traceback.print_exception(e, file=sys.stderr)
    if ok:
        sys.stderr.flush()
        print(summary_table(ok), flush=True)
    lines = [f"{_label(r)}: {_message(e) if isinstance(e, BaseException) else e}" for r, e in bad]
    if len(results) == 1 and lines:
        print(f"error: {lines[0]}", file=sys.stderr)
    elif lines:
        print(f"{len(bad)} of {len(results)} jobs failed (the others ran to the end):", file=sys.stderr)
        print("\n".join(f"  {line}" for line in lines), file=sys.stderr)
    if lines:
        raise SystemExit(1)
