"""Fine-tune a SPOT-Q base policy on the test task's demos (the authors' later SSR variant;
``docs/original_protocol.md`` §5, "Fine-tuning"; the original's ``train_offline.py``).

Recipe (:class:`FinetuneRecipe`, defaults = the original's):
- ``steps`` = 333 optimiser steps per base policy, batch 1. Step i samples, in this order, a demo
  n ~ U{0..N-1}, a progress level p ~ U{1..3} and a primitive ~ U{grasp, place}; the sample is
  the demo's p-th grasp-place pair (the original's ``action_dict[p]``), so the step index in the
  demo is k = 2 (p - 1) + [place]. (Indexing by pair, not by ``progress_before``, also works for
  unstack, whose progress rises on grasps.)
- Label y_k (fixed demo actions, which all succeed):
  - base policy in ``trial_reward_bases`` (default: stack): the SPOT trial reward
    ``rewards.trial_rewards(r_0..r_5, discount)[k]`` over the demo's progress rewards r;
  - otherwise the two-step label ``rewards.two_step_label``: r_k + discount x max of the CURRENT
    network's Q map of the next demo frame (frame k+1, or the demo's final frame after the last
    action) for the next primitive, over that frame's SPOT-Q mask (``masks.action_mask`` with the
    fold's place dilation). Without a final frame the last action is terminal: y = r_5.
  - r_k = ``rewards.action_outcome(fold, ...)``: base reward 1 x progress after the action, e.g.
    [1, 2, 2, 3, 3, 4] for stack, row and vertical_square, [2, 2, 3, 3, 4, 4] for unstack.
- Loss: the SPOT-Q trainer's (``SpotQTrainer.backprop``): Huber (beta 1) between Q at the demo
  action (its rotation, row, col) and y, plus, with ``masked_zero_term``, Huber(Q(argmax), 0)
  when the argmax of that rotation's unmasked Q map lies outside the mask. BatchNorm in train
  mode, as in pretraining. SGD lr 1e-5, momentum 0.9, weight decay 2e-5 (the original).
- ``train``: ``all`` (default; what the original did: ``train_offline.py`` steps the Trainer's SGD
  over ``model.parameters()``, trunks included, nothing frozen) or ``head`` (the head and final
  1x1 conv of both primitives; trunk weights frozen and trunk BatchNorm kept in eval mode).
- Snapshots after every ``snapshot_every`` = 25 steps (after 0-based step i = 24, 49, ...); the
  kept one minimises the mean loss of the ``loss_window`` = 5 steps centred on i (steps i-2..i+2,
  truncated at the end), the original's rule; ties keep the earliest. Loss of step j = the loss
  before step j's update. (The original stored ``model.state_dict()`` without copying, so every
  "snapshot" aliased the final weights and it saved the 333-step model whatever it selected; the
  snapshots here are copies.)
- Determinism: every random draw comes from a generator seeded by (profile, fold, base, seed), so
  ``train=all`` and ``train=head`` see the same samples (a paired ablation).

Fine-tuned checkpoints: ``checkpoints/<profile>/spotq-<base>-ft-<fold>-s<seed>.pt`` (``-fthead-``
for train=head), made by ``python -m ssr.finetune fold=<fold> profile=<profile> seed=<seed>``.
"""
from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from ssr.core.checkpoints import REPO, CheckpointError, read_sidecar
from ssr.core.config import check_task, load_profile
from ssr.core.geometry import PRIMITIVES
from ssr.core.types import Action
from ssr.methods.spotq.loss import spotq_loss
from ssr.methods.spotq.masks import action_mask
from ssr.methods.spotq.network import QNetwork
from ssr.methods.spotq.policy import CHECKPOINT_DIR, SpotQEmbedder, load_spotq_file
from ssr.methods.spotq.rewards import action_outcome, masked_max, trial_rewards, two_step_label

PAIRS = 3


class Layers(str, Enum):
    """Which weights fine-tuning updates."""

    all = "all"     # trunks, head and final layer (the original)
    head = "head"   # head + final 1x1 conv only; trunks frozen (weights and BatchNorm statistics)


@dataclass
class FinetuneRecipe:
    steps: int = 333
    lr: float = 1e-5
    momentum: float = 0.9
    weight_decay: float = 2e-5
    snapshot_every: int = 25
    loss_window: int = 5
    discount: float = 0.65
    train: Layers = Layers.all
    trial_reward_bases: list[str] = field(default_factory=lambda: ["stack"])
    masked_zero_term: bool = True

    def validate(self) -> "FinetuneRecipe":
        if self.steps < self.snapshot_every or self.snapshot_every < 1:
            raise ValueError(f"steps={self.steps} must be >= snapshot_every={self.snapshot_every} >= 1 "
                             "(the kept model is a snapshot)")
        if not 1 <= self.loss_window <= self.steps:
            raise ValueError(f"loss_window={self.loss_window}: must be >= 1 and <= steps={self.steps} "
                             "(a snapshot's mean loss is over that many steps around it)")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount={self.discount}: must be in (0, 1]")
        if not 0.0 < self.lr <= 1.0 or not 0.0 <= self.momentum < 1.0 or self.weight_decay < 0:
            raise ValueError(f"lr={self.lr}, momentum={self.momentum}, weight_decay={self.weight_decay}: need "
                             "0 < lr <= 1, 0 <= momentum < 1 and weight_decay >= 0")
        for t in self.trial_reward_bases:
            check_task(t)
        self.train = Layers(self.train)
        return self


# ---------------------------------------------------------------------------- files
def tag(train: Layers | str) -> str:
    return "ft" if Layers(train) is Layers.all else "fthead"


def finetuned_path(base: str, fold: str, profile_name: str, checkpoint_dir: str | Path | None = None,
                   seed: int = 0, train: Layers | str = Layers.all, folder: str | None = None) -> Path:
    """``<checkpoint_dir>/<folder>/spotq-<base>-ft-<fold>-s<seed>.pt`` (``-fthead-`` for train=head;
    folder: the profile's ``checkpoint_folder``, default ``profile_name``)."""
    if check_task(base) == check_task(fold):
        raise ValueError(f"base policy {base!r} is the fold's own task: SSR never uses it (leave-one-out)")
    return (Path(checkpoint_dir or CHECKPOINT_DIR) / (folder or profile_name)
            / f"spotq-{base}-{tag(train)}-{fold}-s{int(seed)}.pt")


def finetune_command(fold: str, profile_name: str, seed: int = 0, train: Layers | str = Layers.all) -> str:
    extra = "" if Layers(train) is Layers.all else " train=head"
    return f"python -m ssr.finetune fold={fold} profile={profile_name} seed={int(seed)}{extra}"


def load_finetuned(base: str, fold: str, profile_name: str, checkpoint_dir: str | Path | None = None,
                   seed: int = 0, train: Layers | str = Layers.all, demo_sha256s: Sequence[str] | None = None,
                   device: str = "cpu", folder: str | None = None) -> SpotQEmbedder:
    """Base policy ``base`` fine-tuned on ``fold``'s demos, as an embedder named ``<base>-ft-<fold>``.

    Raises CheckpointError (naming the finetune command) when the file is missing or corrupt, was
    fine-tuned on other demos than ``demo_sha256s``, or from a base checkpoint that has since been
    replaced."""
    path = finetuned_path(base, fold, profile_name, checkpoint_dir, seed, train, folder)
    cmd = finetune_command(fold, profile_name, seed, train)
    emb = load_spotq_file(path, cmd, expect_world=load_profile(profile_name).world, device=device,
                          expect={"kind": "spotq-finetune", "profile": profile_name})
    meta = emb.sidecar
    if (meta.get("task"), meta.get("fold"), meta.get("seed")) != (base, fold, int(seed)):
        raise CheckpointError(f"{path} holds base {meta.get('task')!r} fine-tuned on {meta.get('fold')!r} seed "
                              f"{meta.get('seed')}, not {base!r} on {fold!r} seed {seed}. Re-create it with: {cmd}")
    if demo_sha256s is not None and [d["sha256"] for d in meta.get("demos", [])] != list(demo_sha256s):
        raise CheckpointError(f"{path} was fine-tuned on other demos than demos/{profile_name}/{fold}/; "
                              f"re-create it with: {cmd}")
    base_path = REPO / meta.get("base_checkpoint", "")
    if meta.get("base_checkpoint") and base_path.is_file() and base_path.with_suffix(".json").exists() \
            and read_sidecar(base_path).get("sha256") != meta.get("base_sha256"):
        raise CheckpointError(f"{path} was fine-tuned from an older {base_path.name}; re-create it with: {cmd}")
    emb.name = f"{base}-{tag(train)}-{fold}"
    return emb


# ---------------------------------------------------------------------------- labels
@dataclass
class Transition:
    """Demo action k: its frame and action, the next frame (None after the last action), rewards."""

    color: np.ndarray            # (px, px, 3) uint8
    depth: np.ndarray            # (px, px, 3) float32 m
    action: Action
    next_color: np.ndarray | None
    next_depth: np.ndarray | None
    reward: float                # SPOT progress reward r_k
    trial_reward: float          # SPOT trial reward R_k over the demo


def demo_transitions(demo, final: tuple[np.ndarray, np.ndarray] | None, fold: str,
                     discount: float) -> list[Transition]:
    """The 2 x PAIRS transitions of one demo (``ssr.records.demos.Demo``); ``final``: the (colour, depth)
    frame after the last action, or None."""
    from ssr.records.demos import DemoError

    steps = demo.steps
    prims = [s.action.primitive for s in steps]
    if prims != list(PRIMITIVES) * PAIRS:
        raise DemoError(f"demo of {demo.task} (seed {demo.seed}) has actions {prims}; fine-tuning needs "
                        f"{PAIRS} grasp-place pairs")
    rewards = [action_outcome(fold, s.action.primitive, s.progress_before, s.progress_after,
                              s.action.primitive == "grasp").reward for s in steps]
    trial = trial_rewards(rewards, discount)
    nxt = [(s.color, s.depth) for s in steps[1:]] + [final if final is not None else (None, None)]
    return [Transition(s.color, s.depth, s.action, nc, nd, r, R)
            for s, (nc, nd), r, R in zip(steps, nxt, rewards, trial)]


QFn = Callable[[np.ndarray, np.ndarray, str], torch.Tensor]


def step_label(t: Transition, use_trial_reward: bool, q_fn: QFn, discount: float,
               place_dilation_m: float | None, px: int) -> float:
    """Label of one demo transition (module docstring). q_fn(colour, depth, primitive) -> (R, px, px)."""
    if use_trial_reward:
        return float(t.trial_reward)
    if t.next_color is None:
        return two_step_label(t.reward, None, discount, changed=True, success=True, terminal=True)
    prim = "place" if t.action.primitive == "grasp" else "grasp"
    mask = action_mask(t.next_depth[..., 0], prim, place_dilation_m, px)
    return two_step_label(t.reward, masked_max(q_fn(t.next_color, t.next_depth, prim), mask), discount,
                          changed=True, success=True)


# ---------------------------------------------------------------------------- one step
def trainable(net: QNetwork, train: Layers | str) -> list[torch.nn.Parameter]:
    """Parameters fine-tuning updates; for ``head``, trunk parameters get requires_grad=False."""
    if Layers(train) is Layers.all:
        return list(net.parameters())
    out = []
    for sub in net.nets.values():
        for p in list(sub.color_trunk.parameters()) + list(sub.depth_trunk.parameters()):
            p.requires_grad_(False)
        out += list(sub.head.parameters()) + list(sub.final.parameters())
    return out


def set_mode(net: QNetwork, train: Layers | str) -> None:
    """Train-mode BatchNorm, except frozen trunks (train=head) stay in eval mode."""
    net.train()
    if Layers(train) is Layers.head:
        for sub in net.nets.values():
            sub.color_trunk.eval()
            sub.depth_trunk.eval()


def finetune_step(net: QNetwork, opt: torch.optim.Optimizer, color: np.ndarray, depth: np.ndarray, action: Action,
                  label: float, mask: np.ndarray, train: Layers | str = Layers.all,
                  masked_zero_term: bool = True) -> float:
    """One optimiser step towards ``label`` at ``action``; returns the loss before the step.

    Same loss as ``SpotQTrainer.backprop`` (``loss.spotq_loss``): Huber(Q(action), label) +
    [masked_zero_term and the argmax of the unmasked Q map of the action's rotation is outside
    ``mask`` (px, px)] x Huber(Q(argmax), 0)."""
    set_mode(net, train)
    out = net.forward_rotation(color[None], depth[None], action.primitive, [action.rot])[0]
    loss, _ = spotq_loss(out, action.row, action.col, label, mask, masked_zero_term)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return float(loss.detach())


# ---------------------------------------------------------------------------- snapshots
def window_mean(losses: Sequence[float], i: int, window: int) -> float:
    """Mean loss of the ``window`` steps centred on step i (i - (window-1)//2 ...), cut at the ends."""
    lo = max(0, i - (window - 1) // 2)
    hi = min(len(losses), i - (window - 1) // 2 + window)
    return float(np.mean(losses[lo:hi]))


def snapshot_steps(n_steps: int, every: int) -> list[int]:
    """0-based steps after which a snapshot is taken: every-1, 2 every-1, ... < n_steps."""
    return list(range(every - 1, n_steps, every))


def select_snapshot(losses: Sequence[float], every: int = 25, window: int = 5) -> tuple[int, float]:
    """(0-based step i, its window mean) of the snapshot with the lowest window mean; ties: earliest."""
    cands = snapshot_steps(len(losses), every)
    if not cands:
        raise ValueError(f"{len(losses)} losses hold no snapshot (one every {every} steps)")
    means = [window_mean(losses, i, window) for i in cands]
    j = int(np.argmin(means))
    return cands[j], means[j]


# ---------------------------------------------------------------------------- the loop
@dataclass
class FinetuneResult:
    state_dict: dict              # the kept snapshot's weights (CPU copies)
    final_state_dict: dict        # the weights after the last step
    kept_step: int                # steps taken before the kept snapshot (1-based)
    kept_loss: float              # its window-mean loss
    snapshots: list[dict]         # [{"step", "mean_loss"}] for every snapshot
    losses: list[float]
    samples: list[dict]           # [{"demo", "pair", "primitive", "label"}] per step
    wall_time_s: float


def run_seed(profile_name: str, fold: str, base: str, seed: int) -> int:
    return zlib.crc32(f"finetune/{profile_name}/{fold}/{base}/s{int(seed)}".encode())


def _copy(net: QNetwork) -> dict:
    return {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}


def finetune(net: QNetwork, demos: Sequence, finals: Sequence[tuple | None], fold: str, base: str,
             recipe: FinetuneRecipe, seed: int, profile_name: str, progress_bar: bool = False) -> FinetuneResult:
    """Fine-tune ``net`` (base policy ``base``, modified in place) on ``fold``'s demos."""
    from tqdm import tqdm

    from ssr.world.tasks import TASK_SPECS

    recipe.validate()
    if check_task(base) == check_task(fold):
        raise ValueError(f"base policy {base!r} is the fold's own task (leave-one-out)")
    rng = np.random.default_rng(run_seed(profile_name, fold, base, seed))
    torch.manual_seed(run_seed(profile_name, fold, base, seed))
    dilation, px = TASK_SPECS[fold].place_dilation_m, net.px
    trans = [demo_transitions(d, f, fold, recipe.discount) for d, f in zip(demos, finals)]
    opt = torch.optim.SGD(trainable(net, recipe.train), lr=recipe.lr, momentum=recipe.momentum,
                          weight_decay=recipe.weight_decay)
    use_trial = base in recipe.trial_reward_bases
    q_fn = lambda c, d, p: net.q_maps(c, d, p).cpu()  # noqa: E731 - the current weights, eval BN
    losses, samples, snapshots, pending = [], [], [], {}
    best: tuple[int, float, dict] | None = None
    t0 = time.monotonic()
    for i in tqdm(range(recipe.steps), desc=f"finetune {base} on {fold}", unit="step",
                  disable=None if progress_bar else True):
        n, pair, k = int(rng.integers(len(demos))), int(rng.integers(PAIRS)), int(rng.integers(2))
        t = trans[n][2 * pair + k]
        y = step_label(t, use_trial, q_fn, recipe.discount, dilation, px)
        mask = action_mask(t.depth[..., 0], t.action.primitive, dilation, px)
        losses.append(finetune_step(net, opt, t.color, t.depth, t.action, y, mask, recipe.train,
                                    recipe.masked_zero_term))
        samples.append({"demo": n, "pair": pair + 1, "primitive": t.action.primitive, "label": y})
        if (i + 1) % recipe.snapshot_every == 0:
            pending[i] = _copy(net)
        half = (recipe.loss_window - 1) // 2     # a snapshot's window ends at step s - half + window - 1
        for s in [s for s in pending if i + 1 >= min(recipe.steps, s - half + recipe.loss_window)]:
            mean = window_mean(losses, s, recipe.loss_window)
            snapshots.append({"step": s + 1, "mean_loss": mean})
            state = pending.pop(s)
            if best is None or mean < best[1]:
                best = (s, mean, state)
    assert best[0] == select_snapshot(losses, recipe.snapshot_every, recipe.loss_window)[0]
    return FinetuneResult(best[2], _copy(net), best[0] + 1, best[1], snapshots, losses, samples,
                          time.monotonic() - t0)


__all__ = ["FinetuneRecipe", "FinetuneResult", "Layers", "demo_transitions", "finetune", "finetune_command",
           "finetune_step", "finetuned_path", "load_finetuned", "select_snapshot", "step_label", "window_mean"]
