"""Train the TransporterNet baseline on a fold's demos, as a Hydra multirun (no ``-m`` needed).

    python -m baselines.transporter.train fold=row profile=cpu seed=0        # or: python -m ssr.train_transporter
    python -m baselines.transporter.train fold=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2
    python -m baselines.transporter.train fold=row steps=2000                # extend a finished run
    python -m baselines.transporter.train fold=row seed=0 demo_set=noise-5mm # on a named demo set
    python -m baselines.transporter.train --cfg job fold=row                 # one job's config; --help

Each job is one (fold, seed): ``ssr.methods.transporter.train.train_fold`` trains on the fold's
own demos with resume state in ``<run_dir>/<profile>/<fold>/s<seed>/`` and ships
``<checkpoint_dir>/<profile>/transporter-<fold>-s<seed>.pt`` with its sidecar. With
``demo_set=NAME`` it trains on that demo set (``<demo_dir>/sets/NAME/``) and each of those paths
moves under ``sets/NAME/`` of its root, so the shipped checkpoint is never touched: evaluate
``<checkpoint_dir>/sets/NAME/<profile>/transporter-<fold>-s<seed>.pt`` with
``python -m ssr.sweep method=transporter method.options.checkpoint=<that path> fold=<fold>``. The
project's sweeper checks every job before any starts (one line, exit 2), keeps going when a job
fails, and turns Ctrl-C into one line with the resume command; re-running resumes, and a finished
run with as many steps is not retrained. Each finished job prints one JSON line.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from ssr.core.config import TASKS, Profile
from ssr.core.provenance import REPO
from ssr.harness import sweeper as sw

PROG = "python -m baselines.transporter.train"
SUMMARY_KEYS = ("fold", "profile", "seed", "train_steps", "annotated_actions", "final_loss", "wall_time_s", "sha256")


@dataclass
class TransporterTrainCfg:
    profile: Profile = field(default_factory=Profile)
    fold: str = "stack"
    seed: int = 0
    steps: Optional[int] = None       # optimiser steps; null: profile.transporter.train_steps
    n_demos: Optional[int] = None     # null: profile.eval.n_demos
    fresh: bool = False
    run_dir: str = "runs/transporter"
    checkpoint_dir: str = "checkpoints"
    demo_dir: str = "demos"
    demo_set: Optional[str] = None    # a named demo set (python -m ssr.demos ... set=NAME); null: the default demos
    progress_bar: bool = True


ConfigStore.instance().store(name="train_transporter_schema", node=TransporterTrainCfg)


def resolve(cfg: DictConfig) -> TransporterTrainCfg:
    """One composed job config, typed and checked; BadInput names what is wrong."""
    c: TransporterTrainCfg = sw.typed(cfg, TransporterTrainCfg, PROG)
    sw.check_name("fold", c.fold, TASKS, PROG)
    sw.check_profile(c.profile)
    if c.seed < 0:
        raise sw.BadInput(f"seed={c.seed}: training seeds are >= 0")
    if c.steps is not None and c.steps < 0:
        raise sw.BadInput(f"steps={c.steps}: must be >= 0")
    if c.n_demos is not None and c.n_demos < 1:
        raise sw.BadInput(f"n_demos={c.n_demos}: need at least 1")
    sw.nonempty_dirs(c, "run_dir", "checkpoint_dir", "demo_dir")
    from ssr.records.demos import DemoError, demo_set_root

    try:
        demo_set_root(c.demo_set)
    except DemoError as e:
        raise sw.BadInput(str(e)) from None
    sw.check_group_names(cfg, "profile")
    sw.writable_dir(REPO / c.run_dir, "run_dir", "resume states")
    sw.writable_dir(REPO / c.checkpoint_dir, "checkpoint_dir", "the shipped checkpoints")
    return c


def _paths(c: TransporterTrainCfg) -> tuple[Path, Path]:
    """(resume state, checkpoint) of a job (``ssr.methods.transporter.layout``, torch-free)."""
    from ssr.methods.training import RESUME_FILE
    from ssr.methods.transporter.layout import fold_paths

    run_dir, ckpt = fold_paths(c.fold, c.profile.name, c.seed, REPO / c.run_dir, REPO / c.checkpoint_dir, c.demo_set,
                               folder=c.profile.checkpoint_folder)
    return run_dir / RESUME_FILE, ckpt


def _demo_shas(c: TransporterTrainCfg, n: int) -> list[str] | None:
    """The sha256s of the set's first n demo files of the fold (None: one is missing)."""
    from ssr.core.provenance import sha256_file
    from ssr.records.demos import demo_path, demo_set_root

    paths = [demo_path(c.fold, c.profile.name, i, demo_set_root(c.demo_set, REPO / c.demo_dir)) for i in range(n)]
    return [sha256_file(p) for p in paths] if all(p.exists() for p in paths) else None


def _finished(ckpt: Path, c: TransporterTrainCfg, steps: int) -> dict | None:
    """The sidecar of a checkpoint already trained as asked (steps, seed, profile, transporter
    config, demo set), else None. Where the sidecar names its demos' sha256s and the demos are
    here, they must match too: a checkpoint trained on another ``demo_dir=``, or on a set remade
    under its name, is trained again (as a resume state from other demos is refused)."""
    import dataclasses

    from ssr.core.checkpoints import CheckpointError, read_sidecar

    if c.fresh or not ckpt.exists():
        return None
    try:
        meta = read_sidecar(ckpt)
    except CheckpointError:
        return None
    same = (meta.get("train_steps"), meta.get("seed"), meta.get("profile"), meta.get("config", {}).get("transporter"))
    if same != (steps, c.seed, c.profile.name, dataclasses.asdict(c.profile.transporter)):
        return None
    if meta.get("demo_set") != c.demo_set:
        return None
    n = c.profile.eval.n_demos if c.n_demos is None else c.n_demos
    shas = _demo_shas(c, n)
    if c.demo_set is not None and shas is None:   # a set's checkpoint is only as good as its demos
        return None
    if shas is not None and "demo_sha256" in meta and meta["demo_sha256"] != shas:
        return None
    return meta


def run_job(cfg: DictConfig) -> dict:
    """Train (or resume, or find finished) one (fold, seed) and print its JSON line; returns the
    checkpoint's sidecar. Raises BadInput or JobFailed (one line each), KeyboardInterrupt when a
    signal stopped it."""
    sw.die_with_parent()
    c = resolve(cfg)
    from ssr.harness.claims import exclusive
    from ssr.methods.training import ResumeError
    from ssr.methods.transporter.train import TransporterTrainError, train_fold
    from ssr.records.demos import DemoError

    _, ckpt = _paths(c)
    steps = c.profile.transporter.train_steps if c.steps is None else c.steps
    meta = _finished(ckpt, c, steps)
    if meta is None:
        try:
            with exclusive(ckpt, f"{c.fold} seed {c.seed}"):
                res = train_fold(c.fold, c.profile, c.seed, steps, c.n_demos, c.fresh, REPO / c.run_dir,
                                 REPO / c.checkpoint_dir, REPO / c.demo_dir,
                                 c.progress_bar and sys.stderr.isatty(), c.demo_set)
        except (TransporterTrainError, ResumeError, DemoError) as e:
            raise sw.JobFailed(str(e).splitlines()[0]) from None
        if not res.completed:
            raise KeyboardInterrupt
        meta = res.sidecar
    line = {"fold": c.fold, "profile": c.profile.name, **{k: meta.get(k) for k in SUMMARY_KEYS[2:]}}
    if c.demo_set is not None:   # where it went: the path to evaluate (method.options.checkpoint=)
        line.update(demo_set=c.demo_set, checkpoint=str(ckpt.relative_to(REPO) if ckpt.is_relative_to(REPO) else ckpt))
    print(json.dumps(line), flush=True)
    return meta


def _label(cfg: DictConfig) -> str:
    return f"{cfg.fold}/s{cfg.seed}"


def _interrupted(jobs: Sequence[TransporterTrainCfg], t0: float) -> str:
    """How many runs shipped their checkpoint or saved their resume state since t0."""
    paths = [_paths(j) for j in jobs]
    kept = sw.runs_kept([ckpt for _, ckpt in paths], [run for run, _ in paths], t0)
    return f"{kept}; each run in flight saved its state at the signal"


APP = sw.App(prog=PROG, config_name="train_transporter", groups=("fold", "profile"), expands=("fold",),
          check=resolve, label=_label, summary=lambda results: None, interrupted=_interrupted)


main, cli = sw.hydra_app(APP, run_job)   # python -m baselines.transporter.train


if __name__ == "__main__":
    from ssr.train_transporter import cli as _cli  # run as the module, not __main__ (one copy of the schema)

    _cli()
