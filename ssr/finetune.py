"""Fine-tune a fold's three base policies on its demos (SSR with fine-tuning, ``ssr_ccd_ft``).

    python -m ssr.finetune fold=row profile=cpu                  # one fold, seed 0
    python -m ssr.finetune fold=all seed=0,1,2 hydra/launcher=joblib hydra.launcher.n_jobs=2
    python -m ssr.finetune fold=all hydra/launcher=slurm hydra.launcher.partition=P
    python -m ssr.finetune fold=row train=head                   # ablation: head-only fine-tuning

A Hydra multirun (no ``-m``): each job is one (fold, seed). For each base policy b of
``ssr.methods.other_tasks(fold)`` it loads ``checkpoints/<profile>/spotq-<b>-s<seed>.pt``, the
fold's demo files (never a test scene) and runs the recipe of ``ssr.spotq.finetune`` (keys of
``conf/finetune.yaml``), writing ``<out>/<profile>/spotq-<b>-ft-<fold>-s<seed>.pt`` and its sidecar.
A re-run skips a checkpoint whose sidecar matches the base checkpoint, demos and recipe.
"""
from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Optional

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from ssr.config import Profile, check_task, validate_profile
from ssr.spotq.finetune import FinetuneRecipe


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
    from ssr.demos import depth_stack
    from ssr.record import read_trial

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

    from ssr.checkpoints import CheckpointError, git_commit, read_sidecar, save_checkpoint, sha256_file
    from ssr.demos import demo_path, load_demos
    from ssr.spotq import finetune as ft
    from ssr.spotq.policy import checkpoint_path, load_spotq, spotq_payload

    paths = [demo_path(fold, profile.name, i, demo_dir) for i in range(profile.eval.n_demos)]
    demos = load_demos(fold, profile.name, profile.eval.n_demos, demo_dir)
    demo_meta = [{"path": _rel(p), "sha256": sha256_file(p)} for p in paths]
    base_path = checkpoint_path(base, profile.name, checkpoint_dir, seed)
    emb = load_spotq(base, profile.name, checkpoint_dir, device=device, seed=seed)
    target = ft.finetuned_path(base, fold, profile.name, out, seed, recipe.train)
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
    from ssr.checkpoints import REPO

    p = Path(p).resolve()
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


def run_job(cfg: DictConfig | FinetuneJobCfg) -> list[dict]:
    """One (fold, seed): fine-tune the fold's three base policies; returns their sidecars."""
    import torch

    from ssr.checkpoints import REPO, CheckpointError
    from ssr.demos import DemoError
    from ssr.methods import other_tasks
    from ssr.sweep import job_threads

    job = cfg if isinstance(cfg, FinetuneJobCfg) else OmegaConf.to_object(cfg)
    recipe = FinetuneRecipe(**{f.name: getattr(job, f.name) for f in fields(FinetuneRecipe)})
    try:
        check_task(job.fold)
        validate_profile(job.profile)
        recipe.validate()
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    torch.set_num_threads(job_threads(int(job.threads)))
    ckpt, demos = REPO / job.checkpoint_dir, REPO / job.demo_dir
    out = REPO / job.out if job.out else ckpt
    metas = []
    for base in other_tasks(job.fold):
        try:
            meta = finetune_base(base, job.fold, job.profile, job.seed, recipe, ckpt, out, demos, job.device,
                                 job.force, job.progress_bar)
        except (CheckpointError, DemoError) as e:
            raise SystemExit(f"error: cannot fine-tune {base} on {job.fold}: {e}") from None
        print(json.dumps({k: meta.get(k) for k in ("task", "fold", "seed", "train", "steps", "kept_step", "kept_loss",
                                                   "wall_time_s", "sha256")}), flush=True)
        metas.append(meta)
    return metas


@hydra.main(config_path="../conf", config_name="finetune", version_base="1.3")
def main(cfg: DictConfig) -> list[dict]:
    return run_job(cfg)


def expand_folds(argv: list[str]) -> list[str]:
    """``fold=all`` -> one job per task. (The sweep's Hydra sweeper does this for the sweep; this
    app still rewrites its own command line until it uses that sweeper.)"""
    from ssr.config import TASKS

    out = []
    for arg in argv:
        key, _, value = arg.partition("=")
        if key == "fold":
            folds = list(TASKS) if value == "all" else value.split(",")
            bad = [f for f in folds if f not in TASKS]
            if bad:
                raise SystemExit(f"error: unknown fold {bad[0]!r}; valid: {', '.join(TASKS)}, all")
            arg = "fold=" + ",".join(folds)
        out.append(arg)
    return out


if __name__ == "__main__":
    try:
        sys.argv = [sys.argv[0]] + expand_folds(sys.argv[1:])
    except SystemExit as e:
        print(e, file=sys.stderr)
        sys.exit(2)
    main()
