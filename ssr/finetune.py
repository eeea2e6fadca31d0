"""Fine-tune a fold's three base policies on its demos (SSR with fine-tuning, ``ssr_ccd_ft``).

    python -m ssr.finetune fold=row profile=cpu                  # one fold, seed 0
    python -m ssr.finetune fold=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2
    python -m ssr.finetune fold=all hydra/launcher=slurm hydra.launcher.partition=P
    python -m ssr.finetune fold=row train=head                   # ablation: head-only fine-tuning

A Hydra multirun (no ``-m``) on the project's sweeper (``ssr.harness.sweeper``: ``fold=all``, every job
checked before any starts, a failed job listed at the end without stopping the others, a
one-line Ctrl-C with the resume command): each job is one (fold, seed). For each base policy b of
``ssr.methods.other_tasks(fold)`` it loads ``checkpoints/<profile>/spotq-<b>-s<seed>.pt``, the
fold's demo files (never a test scene) and runs the recipe of ``ssr.methods.spotq.finetune`` (keys of
``conf/finetune.yaml``), writing ``<out>/<profile>/spotq-<b>-ft-<fold>-s<seed>.pt`` and its sidecar.
A re-run skips a checkpoint whose sidecar matches the base checkpoint, demos and recipe. Each
finished base policy prints one JSON line.
"""
from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Optional, Sequence

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from ssr.core.config import TASKS, Profile
from ssr.harness import sweeper as sw
from ssr.methods.spotq.finetune import FinetuneRecipe


@dataclass
class FinetuneJobCfg(FinetuneRecipe):
    profile: Profile = field(default_factory=Profile)
    fold: str = "stack"
    seed: int = 0
    checkpoint_dir: str = "checkpoints"
    out: Optional[str] = None
    demo_dir: str = "demos"
    device: str = "cpu"
    threads: int = 0
    progress_bar: bool = True
    force: bool = False


ConfigStore.instance().store(name="finetune_schema", node=FinetuneJobCfg)


def final_frame(path: Path):
    """(colour, depth stack) of a demo file's frame after its last action, or None if absent."""
    from ssr.records import read_trial
    from ssr.records.demos import depth_stack

    rec = read_trial(path)
    colors, heights = rec.images["/live/color"], rec.images["/live/depth"]
    k = len(rec.steps)
    if k not in colors or k not in heights:
        return None
    return colors[k], depth_stack([heights[j] for j in sorted(heights)], k)


def finetune_base(base: str, fold: str, profile: Profile, seed: int, recipe: FinetuneRecipe, checkpoint_dir: Path,
                  out: Path, demo_dir: Path, device: str = "cpu", force: bool = False,
                  progress_bar: bool = False) -> dict:
    """Fine-tune base policy ``base`` on ``fold``'s demos and save it; returns its sidecar."""
    import torch

    from ssr.core.checkpoints import CheckpointError, git_commit, read_sidecar, save_checkpoint, sha256_file
    from ssr.methods.spotq import finetune as ft
    from ssr.methods.spotq.policy import checkpoint_path, load_spotq, spotq_payload
    from ssr.records.demos import demo_path, load_demos

    paths = [demo_path(fold, profile.name, i, demo_dir) for i in range(profile.eval.n_demos)]
    demos = load_demos(fold, profile.name, profile.eval.n_demos, demo_dir)
    demo_meta = [{"path": _rel(p), "sha256": sha256_file(p)} for p in paths]
    base_path = checkpoint_path(base, profile.name, checkpoint_dir, seed, profile.checkpoint_folder)
    emb = load_spotq(base, profile.name, checkpoint_dir, device=device, seed=seed,
                     folder=profile.checkpoint_folder)
    target = ft.finetuned_path(base, fold, profile.name, out, seed, recipe.train, profile.checkpoint_folder)
    recipe_cfg = {f.name: getattr(recipe, f.name) for f in fields(FinetuneRecipe)}
    if target.exists() and not force:
        try:
            old = read_sidecar(target)
        except CheckpointError:
            old = {}
        if (old.get("base_sha256"), old.get("demos"), old.get("config", {}).get("recipe")) == \
                (emb.sha256, demo_meta, json.loads(json.dumps(recipe_cfg))):
            return old
    res = ft.finetune(emb.net, demos, [final_frame(p) for p in paths], fold, base, recipe, seed, profile.name,
                      progress_bar)
    sidecar = {
        "kind": "spotq-finetune", "task": base, "fold": fold, "profile": profile.name, "seed": int(seed),
        "train": recipe.train.value, "base_checkpoint": _rel(base_path), "base_sha256": emb.sha256,
        "base_train_steps": emb.train_steps, "demos": demo_meta,
        "steps": recipe.steps, "train_steps": recipe.steps, "annotated_actions": sum(len(d.steps) for d in demos),
        "kept_step": res.kept_step, "kept_loss": res.kept_loss, "snapshots": res.snapshots,
        "final_loss_mean": float(sum(res.losses[-recipe.loss_window:]) / recipe.loss_window),
        "losses": [round(x, 6) for x in res.losses], "samples": res.samples,
        "wall_time_s": round(res.wall_time_s, 2), "config": {"recipe": recipe_cfg, "profile": asdict(profile)},
        "make_cmd": ft.finetune_command(fold, profile.name, seed, recipe.train), "commit": git_commit(),
        "torch": torch.__version__,
    }
    payload = {**spotq_payload(emb.net, base, profile, res.state_dict), "fold": fold}
    return save_checkpoint(target, payload, sidecar)


def _rel(p: Path) -> str:
    from ssr.core.checkpoints import REPO

    p = Path(p).resolve()
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


DEVICES = ("cpu", "cuda")


def check(job: FinetuneJobCfg) -> FinetuneJobCfg:
    """The checks of one (fold, seed) job; sw.BadInput names what is wrong."""
    sw.check_name("fold", job.fold, TASKS, "python -m ssr.finetune")
    sw.check_profile(job.profile)
    try:
        _recipe(job).validate()
    except ValueError as e:
        raise sw.BadInput(str(e)) from None
    if job.seed < 0:
        raise sw.BadInput(f"seed={job.seed}: training seeds are >= 0")
    if job.threads < 0:
        raise sw.BadInput(f"threads={job.threads}: give 1 or more torch threads per job, or 0 for auto")
    if job.device not in DEVICES and not job.device.startswith("cuda:"):
        raise sw.BadInput(f"device={job.device!r}; valid: {', '.join(DEVICES)}, cuda:N")
    sw.nonempty_dirs(job, "checkpoint_dir", "demo_dir", "out")
    sw.writable_dir(_out_dir(job), "out" if job.out else "checkpoint_dir", "the fine-tuned checkpoints")
    return job


def resolve(cfg: DictConfig) -> FinetuneJobCfg:
    """One composed job config, sw.typed (FinetuneJobCfg) and checked; sw.BadInput names what is wrong."""
    sw.check_group_names(cfg, "profile")
    return check(sw.typed(cfg, FinetuneJobCfg, "python -m ssr.finetune"))


def _recipe(job: FinetuneJobCfg) -> FinetuneRecipe:
    return FinetuneRecipe(**{f.name: getattr(job, f.name) for f in fields(FinetuneRecipe)})


def _out_dir(job: FinetuneJobCfg) -> Path:
    from ssr.core.checkpoints import REPO

    return REPO / (job.out or job.checkpoint_dir)


def run_job(cfg: DictConfig | FinetuneJobCfg) -> list[dict]:
    """One (fold, seed): fine-tune the fold's three base policies; returns their sidecars. Raises
    sw.BadInput or sw.JobFailed (a missing base checkpoint or demo), one line each."""
    import torch

    from ssr.core.checkpoints import REPO, CheckpointError
    from ssr.harness.claims import exclusive
    from ssr.harness.jobs import job_threads
    from ssr.methods import other_tasks
    from ssr.methods.spotq.finetune import finetuned_path
    from ssr.records.demos import DemoError

    sw.die_with_parent()
    job = check(cfg) if isinstance(cfg, FinetuneJobCfg) else resolve(cfg)
    recipe = _recipe(job).validate()
    torch.set_num_threads(job_threads(int(job.threads)))
    ckpt, demos = REPO / job.checkpoint_dir, REPO / job.demo_dir
    metas = []
    for base in other_tasks(job.fold):
        product = finetuned_path(base, job.fold, job.profile.name, _out_dir(job), job.seed, recipe.train,
                                 job.profile.checkpoint_folder)
        try:
            with exclusive(product, f"{base} on {job.fold} seed {job.seed}"):
                meta = finetune_base(base, job.fold, job.profile, job.seed, recipe, ckpt, _out_dir(job), demos,
                                     job.device, job.force, job.progress_bar and sys.stderr.isatty())
        except (CheckpointError, DemoError) as e:
            raise sw.JobFailed(f"cannot fine-tune {base} on {job.fold}: {e}") from None
        print(json.dumps({k: meta.get(k) for k in ("task", "fold", "seed", "train", "steps", "kept_step", "kept_loss",
                                                   "wall_time_s", "sha256")}), flush=True)
        metas.append(meta)
    return metas


# ------------------------------------------------------------------------ the sweeper's hooks


def _label(cfg: DictConfig) -> str:
    return f"{cfg.fold}/s{cfg.seed}" + ("" if str(cfg.train) == "all" else f" train={cfg.train}")


def _interrupted(jobs: Sequence[FinetuneJobCfg], t0: float) -> str:
    """How many fine-tuned checkpoints were written since t0, and where."""
    dirs = list(dict.fromkeys(_out_dir(j) / j.profile.name for j in jobs))
    n = sum(sum(p.stat().st_mtime >= t0 for p in d.glob("spotq-*-ft*-*-s*.pt")) for d in dirs if d.is_dir())
    return (f"{n} fine-tuned checkpoint(s) finished in this run and are kept in {', '.join(map(str, dirs))} "
            "(the base policy in flight is redone)")


APP = sw.App(prog="python -m ssr.finetune", config_name="finetune", groups=("fold", "profile"),
          expands=("fold",), check=resolve, label=_label, summary=lambda results: None, interrupted=_interrupted)


main, cli = sw.hydra_app(APP, run_job)   # python -m ssr.finetune


if __name__ == "__main__":
    from ssr.finetune import cli as _cli  # run as the module ssr.finetune, not __main__ (one copy of the schema)

    _cli()
