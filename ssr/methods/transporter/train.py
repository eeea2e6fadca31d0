"""Train TransporterNet on the test task's demonstrations (batch 1, Adam, SE(2) augmentation).

The command line is ``python -m baselines.transporter.train`` (``ssr.train_transporter``). A fold
is the held-out test task; TransporterNet trains on that task's own demos. A resume state is
written every profile.transporter.checkpoint_every_s under runs/transporter/<profile>/<fold>/s<seed>/
(and on SIGINT/SIGTERM; the loop is ``ssr.methods.training``); rerunning continues from it, and a
larger steps= extends it. At the end checkpoints/<profile>/transporter-<fold>-s<seed>.pt is written
with a JSON sidecar (ssr.core.checkpoints).

Trained on a named demo set (``demo_set=``, ``ssr.records.demos.demo_set_root``), every path moves
under ``sets/<name>/`` of its root (runs/transporter/sets/<name>/..., checkpoints/sets/<name>/...),
so it never touches the shipped checkpoint or its resume state; the set's name and its demos'
sha256s enter the resume signature and the sidecar.
"""
from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from ssr.core.checkpoints import REPO, save_checkpoint
from ssr.core.config import Profile, check_task
from ssr.core.types import Action
from ssr.methods.training import TrainingRun, load_state, save_state, stop_on_signals
from ssr.methods.transporter.augment import sample_se2, se2_warp_image
from ssr.methods.transporter.layout import CHECKPOINT_ROOT, RUN_ROOT, fold_paths, set_root
from ssr.methods.transporter.network import FORMAT, TransporterModel, preprocess


class TransporterTrainError(RuntimeError):
    """Bad demos, or a resume state that does not match the request."""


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
            raise TransporterTrainError(f"demo seed={demo.seed}: {len(steps)} steps; "
                                        "expected alternating grasp, place pairs")
        for i in range(0, len(steps), 2):
            g, p = steps[i], steps[i + 1]
            if g.action.primitive != "grasp" or p.action.primitive != "place":
                raise TransporterTrainError(
                    f"demo seed={demo.seed} steps {i},{i + 1} are {g.action.primitive},{p.action.primitive}; "
                    "expected grasp,place")
            g.action.validate(n_rotations, px), p.action.validate(n_rotations, px)
            color, depth = np.asarray(g.color), np.asarray(g.depth)
            if color.shape != (px, px, 3) or depth.shape != (px, px, 3):
                raise TransporterTrainError(f"demo seed={demo.seed} step {i}: color {color.shape}, "
                                            f"depth {depth.shape}; the profile needs ({px}, {px}, 3) "
                                            "(demos made with another profile?)")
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


def _signature(model, profile: Profile, demos, augment: bool, seed: int, lr: float,
               demo_set: str | None = None) -> dict:
    """What a resume state must agree on (train_steps may grow; threads and save cadence may change).
    The demos enter by seed and by sha256 (another ``demo_dir=``, or a set remade under the same
    name, has other demos at the same seeds); a demo set's run also by the set's name."""
    sig = dict(model=model.config, lr=lr, aug_rot_sigma_deg=profile.transporter.aug_rot_sigma_deg, augment=augment,
               seed=seed, tasks=sorted({d.task for d in demos}), demo_seeds=[int(d.seed) for d in demos],
               demo_sha256=[getattr(d, "sha256", None) for d in demos])
    if demo_set is not None:
        sig.update(demo_set=demo_set)
    return sig


def signature_diff(ours: dict, saved: dict) -> list[str]:
    """The signature keys on which a resume state disagrees with this run. A state saved before
    the default demos' sha256s entered the signature is compared on the rest."""
    keys = set(ours) | set(saved)
    if "demo_sha256" not in saved and "demo_set" not in saved:
        keys.discard("demo_sha256")
    return sorted(k for k in keys if ours.get(k) != saved.get(k))


def _loss_curve(losses: list, n: int = 20) -> list[float]:
    tot = np.array([a + b for a, b in losses], dtype=np.float64)
    if not len(tot):
        return []
    return [round(float(c.mean()), 4) for c in np.array_split(tot, min(n, len(tot)))]


def _make_cmd(sig: dict, profile: Profile) -> str | None:
    """The command that trains this checkpoint again (one fold's demos; None for a mix of tasks)."""
    from ssr.methods.transporter.agent import train_command

    if len(sig["tasks"]) != 1:
        return None
    return train_command(sig["tasks"][0], profile.name, sig["seed"]) + (
        f" demo_set={sig['demo_set']}" if "demo_set" in sig else "")


def _sidecar(profile: Profile, demos, sig: dict, step: int, wall: float, losses: list, n_samples: int) -> dict:
    """How the checkpoint was made: exact optimiser steps, annotated actions (demo steps used), no
    environment actions, wall time over all sessions, the demos, the config and the loss curve."""
    tot = [round(a + b, 4) for a, b in losses]
    w = profile.world
    return dict(
        kind="transporter", method="transporter", fold=sig["tasks"][0] if len(sig["tasks"]) == 1 else None,
        tasks=sig["tasks"], make_cmd=_make_cmd(sig, profile),
        profile=profile.name, train_steps=step, annotated_actions=int(sum(len(d.steps) for d in demos)), actions=0,
        wall_time_s=round(wall, 2), s_per_step=round(wall / step, 4) if step else None, n_demos=len(demos),
        demo_seeds=sig["demo_seeds"], n_samples=n_samples, seed=sig["seed"],
        config=dict(transporter=dataclasses.asdict(profile.transporter), model=sig["model"], lr=sig["lr"],
                    augment=sig["augment"], world=dict(heightmap_px=w.heightmap_px, n_rotations=w.n_rotations)),
        loss_tail=tot[-50:], loss_curve=_loss_curve(losses),
        final_loss=round(float(np.mean(tot[-50:])), 4) if tot else None,
        # which demo files, so a run on another demo folder (demo_dir=) names its demos too
        demo_sha256=[getattr(d, "sha256", None) for d in demos],
        **({"demo_set": sig["demo_set"]} if "demo_set" in sig else {}))


class TransporterRun(TrainingRun):
    """One TransporterNet training run (the unit is an optimiser step on one sampled demo pair)."""

    def __init__(self, demos: Sequence, profile: Profile, steps: int, run_dir: str | os.PathLike, seed: int,
                 augment: bool, lr: float, model: TransporterModel | None, progress: bool,
                 demo_set: str | None = None):
        self.profile, self.demos, self.steps, self.augment, self.progress = profile, demos, steps, augment, progress
        self.run_dir, self.checkpoint_every_s = Path(run_dir), profile.transporter.checkpoint_every_s
        self.samples = samples_from_demos(demos, profile.world.heightmap_px, profile.world.n_rotations)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.model = model if model is not None else TransporterModel.from_profile(profile)  # after the seeding
        self.opt = torch.optim.Adam(self.model.parameters(), lr=lr)
        self.sig = _signature(self.model, profile, demos, augment, seed, lr, demo_set)
        self.step, self.losses, self.wall = 0, [], 0.0

    def units_done(self) -> int:
        return self.step

    def units_total(self) -> int:
        return self.steps

    def restore(self) -> None:
        """Continue from resume.pt; TransporterTrainError when it was made for another run."""
        st = load_state(self.resume_path)
        diff = signature_diff(self.sig, st["signature"])
        if diff:
            raise TransporterTrainError(f"{self.resume_path} was made with different {', '.join(diff)}; "
                                        "pass fresh=true to start over (or delete that directory)")
        if st["step"] > self.steps:
            raise TransporterTrainError(f"{self.resume_path} already has {st['step']} steps > steps={self.steps}; "
                                        "ask for at least that many or pass fresh=true")
        self.model.load_state_dict(st["model"]), self.opt.load_state_dict(st["optim"])
        self.step, self.losses, self.wall = int(st["step"]), [list(x) for x in st["losses"]], float(st["wall_time_s"])
        torch.set_rng_state(st["torch_rng"])
        self.rng.bit_generator.state = st["np_rng"]

    def save_resume(self) -> None:
        save_state(self.resume_path, dict(
            model=self.model.state_dict(), optim=self.opt.state_dict(), step=self.step, losses=self.losses,
            wall_time_s=self.wall, torch_rng=torch.get_rng_state(), np_rng=self.rng.bit_generator.state,
            signature=self.sig))

    def train_step(self) -> None:
        s = self.samples[int(self.rng.integers(len(self.samples)))]
        item = make_item(self.model, s, self.rng if self.augment else None, self.profile.transporter.aug_rot_sigma_deg)
        lp, lq = self.model.loss(item.x, item.pick_flat, item.pick_rc, item.place_flat)
        self.opt.zero_grad(set_to_none=True)
        (lp + lq).backward()
        self.opt.step()
        self.step += 1
        self.losses.append([round(lp.item(), 5), round(lq.item(), 5)])
        now = time.monotonic()
        self.wall, self._t0 = self.wall + (now - self._t0), now

    def after_step(self) -> None:
        if self.step % 10 == 0:
            self._bar.set_postfix(pick=f"{np.mean([a for a, _ in self.losses[-50:]]):.3f}",
                                  place=f"{np.mean([b for _, b in self.losses[-50:]]):.3f}")

    def run(self, stop: Callable[[], bool]) -> bool:
        """Train to ``steps``; False when stopped early. The resume state is saved at the end either way."""
        self.model.train()
        self._t0 = time.monotonic()
        self._bar = tqdm(total=self.steps, initial=self.step, desc="transporter", dynamic_ncols=True,
                         disable=None if self.progress else True)   # None: only on a terminal
        try:
            finished = self.loop(self._bar, stop)
        finally:
            self._bar.close()
        self.save_resume()
        return finished


def train(demos: Sequence, profile: Profile, *, steps: int | None = None, run_dir: str | os.PathLike,
          checkpoint_path: str | os.PathLike | None, seed: int = 0, augment: bool = True, fresh: bool = False,
          lr: float | None = None, progress: bool = True, stop: Callable[[], bool] = lambda: False,
          model: TransporterModel | None = None, demo_set: str | None = None) -> TrainResult:
    """Train (or resume) on ``demos`` for ``steps`` optimiser steps (default profile.transporter.train_steps).

    run_dir holds resume.pt; checkpoint_path (None: skip) gets the final model + sidecar. ``lr``
    overrides profile.transporter.lr (tests). ``demo_set``: the set the demos come from (into the
    resume signature and the sidecar). Deterministic given seed and 1 thread, also across a resume."""
    t = profile.transporter
    steps = t.train_steps if steps is None else int(steps)
    if steps < 0:
        raise TransporterTrainError(f"steps={steps}: must be >= 0")
    if not demos:
        raise TransporterTrainError("no demos to train on")
    run = TransporterRun(demos, profile, steps, run_dir, seed, augment, t.lr if lr is None else float(lr), model,
                         progress, demo_set)
    if run.resume_path.exists() and not fresh:
        run.restore()
    if not run.run(stop):
        return TrainResult(run.model, run.step, False, run.losses, None, None)
    sidecar, path = None, None
    if checkpoint_path is not None:
        path = Path(checkpoint_path)
        payload = dict(format=FORMAT, model_config=run.model.config, state_dict=run.model.state_dict())
        sidecar = save_checkpoint(path, payload, _sidecar(profile, demos, run.sig, run.step, run.wall, run.losses,
                                                          len(run.samples)))
    return TrainResult(run.model, run.step, True, run.losses, sidecar, path)


def train_fold(fold: str, profile: Profile, seed: int = 0, steps: int | None = None, n_demos: int | None = None,
               fresh: bool = False, run_root: str | os.PathLike = RUN_ROOT,
               checkpoint_root: str | os.PathLike = CHECKPOINT_ROOT, demo_root: str | os.PathLike = REPO / "demos",
               progress: bool = True, demo_set: str | None = None) -> TrainResult:
    """Train (or resume) fold ``fold``'s TransporterNet on its ``n_demos`` demos (default
    profile.eval.n_demos); SIGINT/SIGTERM stop it with the resume state saved (``completed`` False).

    Writes ``<run_root>/<profile>/<fold>/s<seed>/resume.pt`` and, when finished,
    ``<checkpoint_root>/<profile>/transporter-<fold>-s<seed>.pt`` with its sidecar; with ``demo_set``
    it reads that set's demos under ``demo_root`` and each root is the set's (``layout.fold_paths``)."""
    from ssr.records.demos import load_demos  # late: the model code does not need the demo stack

    fold = check_task(fold)
    n_demos = profile.eval.n_demos if n_demos is None else int(n_demos)
    torch.set_num_threads(max(1, profile.transporter.threads))
    demos = load_demos(fold, profile.name, n_demos, root=set_root(demo_root, demo_set))
    if len(demos) < n_demos:
        raise TransporterTrainError(f"load_demos({fold!r}, {profile.name!r}, {n_demos}) returned {len(demos)} demos")
    run_dir, ckpt = fold_paths(fold, profile.name, seed, run_root, checkpoint_root, demo_set,
                                folder=profile.checkpoint_folder)
    with stop_on_signals() as stop:
        return train(demos, profile, steps=steps, run_dir=run_dir, checkpoint_path=ckpt, seed=int(seed), fresh=fresh,
                     stop=stop, progress=progress, demo_set=demo_set)
