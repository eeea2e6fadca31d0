"""Train TransporterNet on the test task's demonstrations (batch 1, Adam, SE(2) augmentation).

    python -m baselines.transporter.train fold=row profile=cpu [steps=N] [seed=0] [n_demos=2] [fresh=true]

A fold is the held-out test task; TransporterNet trains on that task's own demos. A resume state is
written every profile.transporter.checkpoint_every_s under runs/transporter/<profile>/<fold>/ (and on
SIGINT/SIGTERM); rerunning the same command continues from it, and a larger steps= extends it. At the
end checkpoints/<profile>/transporter-<fold>-s<seed>.pt is written with a JSON sidecar (ssr.core.checkpoints).
"""
from __future__ import annotations

import dataclasses
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from ssr.core.checkpoints import REPO, save_checkpoint
from ssr.core.config import TASKS, Profile, check_task, load_profile
from ssr.core.types import Action
from ssr.methods.transporter.augment import sample_se2, se2_warp_image
from ssr.methods.transporter.network import FORMAT, TransporterModel, preprocess

CLI_KEYS = ("fold", "profile", "steps", "seed", "n_demos", "fresh")


class TransporterTrainError(RuntimeError):
    """Bad demos, a resume state that does not match the request, or bad command-line arguments."""


@dataclass
class Sample:
    """One annotated pick-and-place: the scene before the grasp and the (grasp, place) actions.
    color (px, px, 3) uint8; height (px, px) float32 metres."""
    color: np.ndarray
    height: np.ndarray
    pick: Action
    place: Action
    demo_seed: int
    step_index: int


@dataclass
class TrainItem:
    """A (possibly augmented) sample as the model consumes it: x (1, 6, px, px), flat labels."""
    x: torch.Tensor
    pick_flat: int
    pick_rc: tuple[int, int]
    place_flat: int
    theta: float


def samples_from_demos(demos: Sequence, px: int, n_rotations: int) -> list[Sample]:
    """Pair every grasp step with the place step after it. Demos must alternate grasp, place."""
    out = []
    for demo in demos:
        steps = list(demo.steps)
        if not steps or len(steps) % 2:
            raise TransporterTrainError(f"demo seed={demo.seed}: {len(steps)} steps; expected alternating grasp, place pairs")
        for i in range(0, len(steps), 2):
            g, p = steps[i], steps[i + 1]
            if g.action.primitive != "grasp" or p.action.primitive != "place":
                raise TransporterTrainError(
                    f"demo seed={demo.seed} steps {i},{i + 1} are {g.action.primitive},{p.action.primitive}; "
                    "expected grasp,place")
            g.action.validate(n_rotations, px), p.action.validate(n_rotations, px)
            color, depth = np.asarray(g.color), np.asarray(g.depth)
            if color.shape != (px, px, 3) or depth.shape != (px, px, 3):
                raise TransporterTrainError(f"demo seed={demo.seed} step {i}: color {color.shape}, depth {depth.shape}; "
                                            f"the profile needs ({px}, {px}, 3) (demos made with another profile?)")
            out.append(Sample(color.astype(np.uint8), depth[..., 0].astype(np.float32), g.action, p.action,
                              int(demo.seed), i))
    return out


def make_item(model: TransporterModel, s: Sample, rng: np.random.Generator | None, rot_sigma_deg: float) -> TrainItem:
    """Augment (rng given) with a random SE(2) transform keeping pick and place inside, and build labels.

    The content turns by +theta, so the grasp yaw label turns by +theta (the augmentation's inverse
    warp turns by -theta, which is the "reduced by the augmentation rotation" of ravens-style code);
    the place label is relative and does not change."""
    pick_rc, place_rc, theta = (s.pick.row, s.pick.col), (s.place.row, s.place.col), 0.0
    color, height = s.color, s.height
    if rng is not None:
        theta, t, (pick_rc, place_rc) = sample_se2(rng, model.px, [pick_rc, place_rc], rot_sigma_deg)
        color = se2_warp_image(color, theta, t)
        height = se2_warp_image(height[..., None], theta, t)[..., 0]
    return TrainItem(preprocess(color, height), model.pick_label(s.pick.rot, *pick_rc, aug_theta=theta), pick_rc,
                     model.place_label(s.pick.rot, s.place.rot, *place_rc), theta)


@dataclass
class TrainResult:
    model: TransporterModel
    steps: int                     # optimiser steps done in total (across resumes)
    completed: bool                # False when stopped early (resume state saved, no final checkpoint)
    losses: list                   # [pick_loss, place_loss] per step
    sidecar: dict | None
    checkpoint_path: Path | None


def _signature(model, profile: Profile, demos, augment: bool, seed: int, lr: float) -> dict:
    """What a resume state must agree on (train_steps may grow; threads and save cadence may change)."""
    return dict(model=model.config, lr=lr, aug_rot_sigma_deg=profile.transporter.aug_rot_sigma_deg, augment=augment,
                seed=seed, tasks=sorted({d.task for d in demos}), demo_seeds=[int(d.seed) for d in demos])


def _save_resume(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _loss_curve(losses: list, n: int = 20) -> list[float]:
    tot = np.array([a + b for a, b in losses], dtype=np.float64)
    if not len(tot):
        return []
    return [round(float(c.mean()), 4) for c in np.array_split(tot, min(n, len(tot)))]


def _sidecar(profile: Profile, demos, sig: dict, step: int, wall: float, losses: list, n_samples: int) -> dict:
    """How the checkpoint was made: exact optimiser steps, annotated actions (demo steps used), no
    environment actions, wall time over all sessions, the demos, the config and the loss curve."""
    tot = [round(a + b, 4) for a, b in losses]
    w = profile.world
    return dict(
        method="transporter", fold=sig["tasks"][0] if len(sig["tasks"]) == 1 else None, tasks=sig["tasks"],
        profile=profile.name, train_steps=step, annotated_actions=int(sum(len(d.steps) for d in demos)), actions=0,
        wall_time_s=round(wall, 2), s_per_step=round(wall / step, 4) if step else None, n_demos=len(demos),
        demo_seeds=sig["demo_seeds"], n_samples=n_samples, seed=sig["seed"],
        config=dict(transporter=dataclasses.asdict(profile.transporter), model=sig["model"], lr=sig["lr"],
                    augment=sig["augment"], world=dict(heightmap_px=w.heightmap_px, n_rotations=w.n_rotations)),
        loss_tail=tot[-50:], loss_curve=_loss_curve(losses),
        final_loss=round(float(np.mean(tot[-50:])), 4) if tot else None)


def train(demos: Sequence, profile: Profile, *, steps: int | None = None, run_dir: str | os.PathLike,
          checkpoint_path: str | os.PathLike | None, seed: int = 0, augment: bool = True, fresh: bool = False,
          lr: float | None = None, progress: bool = True, stop: Callable[[], bool] = lambda: False,
          model: TransporterModel | None = None) -> TrainResult:
    """Train (or resume) on ``demos`` for ``steps`` optimiser steps (default profile.transporter.train_steps).

    run_dir holds resume.pt; checkpoint_path (None: skip) gets the final model + sidecar. ``lr``
    overrides profile.transporter.lr (tests). Deterministic given seed and 1 thread, also across a resume."""
    t = profile.transporter
    steps = t.train_steps if steps is None else int(steps)
    if steps < 0:
        raise TransporterTrainError(f"steps={steps}: must be >= 0")
    if not demos:
        raise TransporterTrainError("no demos to train on")
    samples = samples_from_demos(demos, profile.world.heightmap_px, profile.world.n_rotations)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = model if model is not None else TransporterModel.from_profile(profile)
    lr = t.lr if lr is None else float(lr)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sig = _signature(model, profile, demos, augment, seed, lr)
    resume = Path(run_dir) / "resume.pt"
    step, losses, wall = 0, [], 0.0
    if resume.exists() and not fresh:
        st = torch.load(resume, map_location="cpu", weights_only=True)
        diff = sorted(k for k in set(sig) | set(st["signature"]) if sig.get(k) != st["signature"].get(k))
        if diff:
            raise TransporterTrainError(f"{resume} was made with different {', '.join(diff)}; "
                                        "pass fresh=true to start over (or delete that directory)")
        if st["step"] > steps:
            raise TransporterTrainError(f"{resume} already has {st['step']} steps > steps={steps}; "
                                        "ask for at least that many or pass fresh=true")
        model.load_state_dict(st["model"]), opt.load_state_dict(st["optim"])
        step, losses, wall = int(st["step"]), [list(x) for x in st["losses"]], float(st["wall_time_s"])
        torch.set_rng_state(st["torch_rng"])
        rng.bit_generator.state = st["np_rng"]

    def state() -> dict:
        return dict(model=model.state_dict(), optim=opt.state_dict(), step=step, losses=losses, wall_time_s=wall,
                    torch_rng=torch.get_rng_state(), np_rng=rng.bit_generator.state, signature=sig)

    model.train()
    last_save, t0 = time.monotonic(), time.monotonic()
    bar = tqdm(total=steps, initial=step, desc="transporter", disable=not progress, dynamic_ncols=True)
    stopped = False
    try:
        while step < steps:
            if stop():
                stopped = True
                break
            s = samples[int(rng.integers(len(samples)))]
            item = make_item(model, s, rng if augment else None, t.aug_rot_sigma_deg)
            lp, lq = model.loss(item.x, item.pick_flat, item.pick_rc, item.place_flat)
            opt.zero_grad(set_to_none=True)
            (lp + lq).backward()
            opt.step()
            step += 1
            losses.append([round(lp.item(), 5), round(lq.item(), 5)])
            now = time.monotonic()
            wall, t0 = wall + (now - t0), now
            bar.update(1)
            if step % 10 == 0:
                bar.set_postfix(pick=f"{np.mean([a for a, _ in losses[-50:]]):.3f}",
                                place=f"{np.mean([b for _, b in losses[-50:]]):.3f}")
            if now - last_save >= t.checkpoint_every_s:
                _save_resume(resume, state())
                last_save = time.monotonic()
    finally:
        bar.close()
    _save_resume(resume, state())  # not on an exception: the state may be mid-step; the periodic one stands
    if stopped:
        return TrainResult(model, step, False, losses, None, None)
    sidecar, path = None, None
    if checkpoint_path is not None:
        path = Path(checkpoint_path)
        payload = dict(format=FORMAT, model_config=model.config, state_dict=model.state_dict())
        sidecar = save_checkpoint(path, payload, _sidecar(profile, demos, sig, step, wall, losses, len(samples)))
    return TrainResult(model, step, True, losses, sidecar, path)


def _parse(argv: list[str]) -> dict:
    args = {}
    for a in argv:
        k, eq, v = a.partition("=")
        if not eq or k not in CLI_KEYS:
            raise TransporterTrainError(f"bad argument {a!r}; use key=value with keys: {', '.join(CLI_KEYS)}")
        args[k] = v
    if "fold" not in args:
        raise TransporterTrainError(f"fold= is required; valid: {', '.join(TASKS)}")
    return args


def _truthy(v: str) -> bool:
    if v.lower() in ("1", "true", "yes"):
        return True
    if v.lower() in ("0", "false", "no"):
        return False
    raise TransporterTrainError(f"fresh={v!r}: use true or false")


def main(argv: list[str] | None = None, root: str | os.PathLike = REPO) -> TrainResult:
    """The command line. root: where runs/ and checkpoints/ go (the repo; tests use a temporary one)."""
    args = _parse(sys.argv[1:] if argv is None else argv)
    fold = check_task(args["fold"])
    profile = load_profile(args.get("profile", "cpu"))
    n_demos = int(args.get("n_demos", profile.eval.n_demos))
    torch.set_num_threads(max(1, profile.transporter.threads))
    from ssr.records.demos import load_demos  # imported here so the model code does not need the demo stack
    demos = load_demos(fold, profile.name, n_demos)
    if len(demos) < n_demos:
        raise TransporterTrainError(f"load_demos({fold!r}, {profile.name!r}, {n_demos}) returned {len(demos)} demos")
    flag = {"stop": False}

    def on_signal(signum, _frame):
        flag["stop"] = True
        print(f"\nsignal {signum}: saving the resume state after this step", file=sys.stderr)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    run_dir = Path(root) / "runs" / "transporter" / profile.name / fold / f"s{int(args.get('seed', 0))}"
    seed = int(args.get("seed", 0))
    ckpt = Path(root) / "checkpoints" / profile.name / f"transporter-{fold}-s{seed}.pt"
    try:
        res = train(demos, profile, steps=int(args["steps"]) if "steps" in args else None, run_dir=run_dir,
                    checkpoint_path=ckpt, seed=seed, fresh=_truthy(args.get("fresh", "false")),
                    stop=lambda: flag["stop"])
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if res.completed:
        sc = res.sidecar
        print(f"wrote {ckpt}: {sc['train_steps']} steps, {sc['wall_time_s']} s ({sc['s_per_step']} s/step), "
              f"final loss {sc['final_loss']}")
    else:
        print(f"stopped at step {res.steps}; rerun the same command to resume from {run_dir / 'resume.pt'}")
    return res


def cli() -> None:
    """``python -m baselines.transporter.train ...``: one-line errors instead of tracebacks."""
    try:
        main()
    except (TransporterTrainError, ValueError) as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    cli()
