"""SPOT-Q training on the simulated world (``docs/original_protocol.md`` §5).

One training action:
1. Q maps of the observation (all rotations, the primitive the gripper state implies).
2. Exploration as the original (``--random_actions``): with probability eps = max(0.5 decay^t,
   0.01) the step explores, and an exploring step takes a uniformly random allowed
   (rot, row, col) half the time (so random actions come at rate eps / 2); every other step
   takes the masked argmax.
3. Step the world; the scripted observer's progress gives the SPOT progress reward.
4. Two-step label y = r + gamma * max(masked Q of the next observation's primitive); the
   future term is 0 when the action failed and nothing changed, and on a trial-ending failure
   (reversal, topple, a block off the table, unstable physics), whose reward and label are 0.
5. One backprop on this action (Huber, beta 1, at the executed pixel of the executed rotation),
   plus the masked zero-label term: if the argmax of that rotation's UNMASKED Q map lies in the
   masked region, that pixel is also pushed toward 0. The same loss is used for replays.
6. ``replay_per_action`` surprise-prioritised replays (``ssr.methods.spotq.replay``) on trial-reward
   labels of completed trials. Every backprop is one optimiser step (batch 1), counted in
   ``train_steps``, as in the original (20k actions gave 60k train steps).
7. When the trial ends (world done, or a reversal, which ends a training trial) the SPOT trial
   rewards of its actions become their replay labels and the world resets with the next
   training seed.

Resume: ``runs/pretrain/<profile>/<task>/s<seed>/resume.pt`` is written every ``checkpoint_every_s``
and at the end (network, optimiser, replay, RNG states, counters, learning curve); re-running
the same command continues from it. The trial cut by a kill cannot be restored (the physics
state is not saved): its actions stay counted, it is closed as a partial trial and training
goes on with the next seed.

Every ``eval_every_actions`` actions (every half of that once ``eval_dense_from`` of the budget
is done: the choice near the end matters most) the weights are scored by greedy success on
``eval_trials`` validation seeds (never test or demo seeds); at the end the final weights are
scored too, and the best of them is shipped, ranked as the original's ``choose_testing_snapshot``
ranks snapshots: trial success first, then action efficiency (fewer validation actions); ties go
to the later snapshot. Each validation, with its 95% Wilson interval, is written to the learning
curve (``val_success``, ``val_ci_low``, ``val_ci_high``) and the sidecar. The choice is written
to ``checkpoints/<profile>/spotq-<task>-s<seed>.pt`` with its sidecar.

Reload rule (``spotq.reload_on_decline``, on by default; ``ssr.methods.spotq.reload``): as the original,
when a running success rate (over the last 500 actions) falls sharply below its best, the weights
and optimiser state go back to the snapshot that set the best running trial success; the decline
is judged on Wilson bounds so that noise alone rarely fires it. Checked at the end of each
training trial; every reload is listed in the sidecar (``reloads``) and drawn on the curve.
"""
from __future__ import annotations

import copy
import csv
import os
import random
import time
import zlib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ssr.core.checkpoints import REPO, git_commit, read_sidecar, save_checkpoint
from ssr.core.config import TASKS, Profile, check_task
from ssr.core.stats import wilson
from ssr.core.types import Action, Observation
from ssr.methods.spotq.loss import spotq_loss
from ssr.methods.spotq.masks import action_mask
from ssr.methods.spotq.network import QNetwork
from ssr.methods.spotq.policy import (
    SpotQEmbedder,
    SpotQPolicy,
    checkpoint_path,
    evaluate_greedy,
    masked_argmax,
    pretrain_command,
    spotq_payload,
)
from ssr.methods.spotq.reload import DeclineWatch
from ssr.methods.spotq.replay import ReplayBuffer
from ssr.methods.spotq.rewards import action_outcome, change_detected, masked_max, trial_rewards, two_step_label
from ssr.methods.training import ResumeError, TrainingRun, load_state, save_state
from ssr.world.tasks import TASK_SPECS

RUN_ROOT = REPO / "runs" / "pretrain"
TRAIN_SEED_BASE = 1_000_000       # training scenes: TRAIN_SEED_BASE * (task index + 1) + trial index
VAL_TASK_STRIDE = 1000            # validation scenes: eval.val_seed_base + 1000 * task index + i
REPLAY_BUDGET_BYTES = 1 << 30     # replay capacity = min(train_actions, this / bytes per entry)
EPS_START, EPS_MIN = 0.5, 0.01
FAIL_ENDS = ("left_workspace", "unstable", "topple")
PLOT_EVERY_S = 60.0
RESUME_FORMAT = 1
# Config keys that may change between a run and its resume; anything else must match.
RESUMABLE_CHANGES = {"spotq": {"train_actions", "checkpoint_every_s", "eval_trials", "eval_every_actions",
                               "eval_dense_from", "threads"},
                     "eval": {"trials", "n_demos", "seed_base", "demo_seed_base"}, "transporter": None}
CURVE_FIELDS = ("trial", "seed", "actions", "trial_actions", "success", "end_reason", "max_progress",
                "grasp_rate", "place_rate", "epsilon", "train_steps", "wall_time_s", "val_success",
                "val_ci_low", "val_ci_high", "reload_to")
RANDOM_WHEN_EXPLORING = 0.5       # original: an exploring step is a random unmasked action half the time


def epsilon(t: int, decay: float) -> float:
    """Exploration probability after t actions: max(0.5 * decay^t, 0.01)."""
    return max(EPS_START * decay ** t, EPS_MIN)


SEED_STRIDE = 100_000_000        # training scenes of seed k are shifted by k * SEED_STRIDE


def train_seed(task: str, trial: int, seed: int = 0) -> int:
    """Scene seed of training trial ``trial`` of run seed ``seed``: disjoint across tasks and seeds,
    and from the test (1e5 + ...), validation (5e5 + ...) and demo (9e5 + ...) seeds."""
    return SEED_STRIDE * int(seed) + TRAIN_SEED_BASE * (TASKS.index(check_task(task)) + 1) + int(trial)


def validation_due(actions: int, cfg) -> bool:
    """Whether a validation runs after ``actions`` training actions (before the final one):
    every ``eval_every_actions``, and every half of that from ``eval_dense_from`` of the budget."""
    every = int(cfg.eval_every_actions)
    if every <= 0 or actions <= 0 or actions >= cfg.train_actions:
        return False
    if actions % every == 0:
        return True
    half = every // 2
    return half > 0 and actions % half == 0 and actions >= cfg.eval_dense_from * cfg.train_actions


def val_seeds(task: str, profile: Profile) -> list[int]:
    base = profile.eval.val_seed_base + VAL_TASK_STRIDE * TASKS.index(check_task(task))
    return [base + i for i in range(profile.spotq.eval_trials)]


def run_seed(task: str, profile_name: str, seed: int = 0) -> int:
    """Seed of numpy / torch / python RNGs (network init, exploration) for one (profile, task, seed)
    run. Seed 0 keeps the pre-seed value so old runs stay reproducible."""
    return zlib.crc32(f"spotq/{profile_name}/{task}".encode() + (f"/s{int(seed)}".encode() if seed else b""))


def default_world_factory(task: str, profile: Profile):
    from ssr.world.env import BlockWorld  # imported here: pybullet only when a world is built
    return BlockWorld(task, profile)


@dataclass
class Counters:
    """What a run has cost so far (all carried across resumes)."""

    actions: int = 0
    train_steps: int = 0
    annotated_actions: int = 0    # = actions: the scripted observer annotated every one
    trials: int = 0               # trials that ended (success, budget, failure or reversal)
    successes: int = 0
    partial_trials: int = 0       # trials cut by a kill/resume or by the end of training
    trials_started: int = 0
    grasps: int = 0
    grasp_successes: int = 0
    places: int = 0
    place_successes: int = 0
    wall_time_s: float = 0.0


@dataclass
class TrialLog:
    """The trial in progress: its replay slots, rewards and statistics."""

    index: int = 0
    seed: int = 0
    slots: list = None
    ids: list = None
    rewards: list = None
    grasps: int = 0
    grasp_ok: int = 0
    places: int = 0
    place_ok: int = 0
    max_progress: int = 1

    def __post_init__(self):
        self.slots, self.ids, self.rewards = self.slots or [], self.ids or [], self.rewards or []


class SpotQTrainer(TrainingRun):
    """Train (or resume) one task's SPOT-Q policy and ship its checkpoint.

    run_dir: resume state and learning curve (default ``runs/pretrain/<profile>/<task>/s<seed>``).
    seed: the training seed: network initialisation, exploration and training scenes (validation
    and test scenes are the same for every seed).
    checkpoint_dir: root of shipped checkpoints (default the repo's ``checkpoints``).
    world_factory(task, profile) -> a BlockWorld-like object (tests may pass their own).
    bar_position: the progress bar's terminal line (parallel jobs each take their own).
    """

    def __init__(self, task: str, profile: Profile, run_dir: str | Path | None = None,
                 checkpoint_dir: str | Path | None = None, device: str = "auto", progress_bar: bool = True,
                 world_factory: Callable = default_world_factory, seed: int = 0, bar_position: int = 0):
        self.task = check_task(task)
        if int(seed) < 0:
            raise ValueError(f"seed={seed}: training seeds are >= 0")
        self.seed = int(seed)
        self.profile = profile
        self.cfg = profile.spotq
        self.px, self.R = profile.world.heightmap_px, profile.world.n_rotations
        self.dilation = TASK_SPECS[task].place_dilation_m
        self.run_dir = Path(run_dir) if run_dir else RUN_ROOT / profile.name / task / f"s{self.seed}"
        self.checkpoint_dir = checkpoint_dir
        self.progress_bar = progress_bar
        self.bar_position = int(bar_position)
        self.world_factory = world_factory
        self.device = torch.device("cuda" if device == "auto" and torch.cuda.is_available()
                                   else ("cpu" if device == "auto" else device))
        torch.set_num_threads(max(1, int(self.cfg.threads)))
        seed = run_seed(task, profile.name, self.seed)
        random.seed(seed)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        # channels_last: measured 10-25 % faster convolutions on one CPU core (python -m ssr.bench spotq)
        self.net = QNetwork(profile.world, self.cfg).to(self.device, memory_format=torch.channels_last)
        self.opt = self._optimizer()
        capacity = max(1, min(self.cfg.train_actions, REPLAY_BUDGET_BYTES // ReplayBuffer.entry_bytes(self.px)))
        self.replay = ReplayBuffer(self.px, capacity, use_trial_reward=True)
        self.c = Counters()
        self.trial = TrialLog()
        self.curve: list[dict] = []
        self.best: dict | None = None         # best validated snapshot {"actions", "success_rate", "n", "state_dict"}
        self.validations: list[dict] = []     # every validation: {"actions", "success_rate", "val_actions"}
        self.finished = False
        self.watch = DeclineWatch()           # running rates for the reload rule and the progress bar
        self.reload_target: dict | None = None   # {"actions", "rate", "state_dict", "optim"}
        self.reloads: list[dict] = []

    # ------------------------------------------------------------------ setup
    def _optimizer(self) -> torch.optim.Optimizer:
        c = self.cfg
        if c.optimizer == "sgd":
            return torch.optim.SGD(self.net.parameters(), lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay)
        if c.optimizer == "adam":
            return torch.optim.Adam(self.net.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        raise ValueError(f"spotq.optimizer={c.optimizer!r}; valid: sgd, adam")

    @property
    def shipped_path(self) -> Path:
        return checkpoint_path(self.task, self.profile.name, self.checkpoint_dir, self.seed,
                               self.profile.checkpoint_folder)

    @property
    def curve_title(self) -> str:
        return f"SPOT-Q {self.task} ({self.profile.name}, seed {self.seed})"

    def _train_world_profile(self) -> Profile:
        return replace(self.profile, world=replace(self.profile.world, max_trial_actions=self.cfg.trial_actions))

    # ------------------------------------------------------------------ main entry
    def run(self) -> dict:
        """Train to ``spotq.train_actions`` (resuming if a resume file exists), validate, ship.

        Returns the shipped checkpoint's sidecar."""
        self.load_resume()
        if self.c.actions < self.cfg.train_actions:
            self.finished = False
            self.train()
        elif self.finished and self.shipped_path.exists():
            meta = read_sidecar(self.shipped_path)
            if meta.get("actions") == self.c.actions and meta.get("train_steps") == self.c.train_steps:
                return meta  # already trained and shipped: nothing to do
        return self.ship()

    def train(self) -> None:
        from tqdm import tqdm

        start, wall0 = time.monotonic(), self.c.wall_time_s
        self._clock = lambda: wall0 + time.monotonic() - start
        self._last_plot = time.monotonic()
        self._world = world = self.world_factory(self.task, self._train_world_profile())
        try:
            self._obs = self._start_trial(world)
            self._q = self.net.q_maps(self._obs.color, self._obs.depth, self._obs.primitive).cpu()
            self._bar = tqdm(total=self.cfg.train_actions, initial=self.c.actions, unit="act", dynamic_ncols=True,
                             desc=f"spotq {self.task}", position=self.bar_position,
                             disable=None if self.progress_bar else True)   # None: only on a terminal
            with self._bar:
                self.loop(self._bar)
            self._close_trial(partial=True)
            self.finished = True
            self.save_resume(plot=True)
        finally:
            world.close()

    # TrainingRun: the unit is one environment action
    @property
    def checkpoint_every_s(self) -> float:
        return self.cfg.checkpoint_every_s

    def units_done(self) -> int:
        return self.c.actions

    def units_total(self) -> int:
        return self.cfg.train_actions

    def train_step(self) -> None:
        self._obs, self._q = self.step(self._world, self._obs, self._q)

    def after_step(self) -> None:
        self._bar.set_postfix(self._postfix(), refresh=False)
        if validation_due(self.c.actions, self.cfg):
            self._snapshot_eval()

    # ------------------------------------------------------------------ one action
    def step(self, world, obs: Observation, q: torch.Tensor) -> tuple[Observation, torch.Tensor]:
        """Act once, learn from it, and return the next observation and its Q maps."""
        prim = obs.primitive
        mask = action_mask(obs.height, prim, self.dilation, self.px)
        eps = epsilon(self.c.actions, self.cfg.explore_decay)
        explore = self.rng.random() < eps
        if explore and self.rng.random() < RANDOM_WHEN_EXPLORING:
            rot = int(self.rng.integers(self.R))
            row, col = divmod(int(self.rng.choice(np.flatnonzero(mask))), self.px)
        else:
            rot, row, col, _ = masked_argmax(q, mask)
        action = Action(prim, rot, row, col)
        predicted = float(q[rot, row, col])
        res = world.step(action)
        self.c.actions += 1
        self.c.annotated_actions += 1

        out = action_outcome(self.task, prim, obs.progress, res.progress, res.grasp_success,
                             world_reversal=res.reversal or getattr(res, "transition", "ok") != "ok")
        failed_end = out.reversal or res.end_reason in FAIL_ENDS
        reward = 0.0 if failed_end else out.reward
        success = out.success and not failed_end
        trial_over = res.done or out.reversal
        q_next = None
        if failed_end:
            label = 0.0
        else:
            q_next = self.net.q_maps(res.obs.color, res.obs.depth, res.obs.primitive).cpu()
            changed = change_detected(obs.height, res.obs.height) or bool(res.grasp_success)
            next_mask = action_mask(res.obs.height, res.obs.primitive, self.dilation, self.px)
            label = two_step_label(reward, masked_max(q_next, next_mask), self.cfg.discount, changed, success)
        slot = self.replay.add(obs.color, obs.depth, action, success, reward, label, predicted, self.trial.index)
        self._log_action(prim, success, res.progress, slot, reward)

        self.backprop(obs.color, obs.depth, action, label, mask)
        for _ in range(self.cfg.replay_per_action):
            s = self.replay.sample(prim, success, self.rng)
            if s is None:
                break
            color, depth, a, y = self.replay.get(s)
            m = action_mask(depth[..., 0], a.primitive, self.dilation, self.px)
            self.replay.set_predicted(s, self.backprop(color, depth, a, y, m))

        if not trial_over:
            return res.obs, q_next
        self._close_trial(partial=False, success=bool(res.success),
                          end_reason="reversal" if out.reversal and not res.done else res.end_reason)
        self._maybe_reload()
        obs = self._start_trial(world)
        return obs, self.net.q_maps(obs.color, obs.depth, obs.primitive).cpu()

    def backprop(self, color: np.ndarray, depth: np.ndarray, action: Action, label: float,
                 mask: np.ndarray) -> float:
        """One optimiser step on one executed action; returns Q at the action before the step.

        Loss: ``loss.spotq_loss``: Huber(Q(action), label) + [argmax of the unmasked Q map of the
        action's rotation is masked] * Huber(Q(argmax), 0)."""
        self.net.train()
        out = self.net.forward_rotation(color[None], depth[None], action.primitive, [action.rot])[0]
        loss, pred = spotq_loss(out, action.row, action.col, label, mask)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.c.train_steps += 1
        return float(pred.detach())

    # ------------------------------------------------------------------ trials and statistics
    def _start_trial(self, world, max_skips: int = 10) -> Observation:
        """Reset the world with the next training seed; a seed the world cannot build a scene for
        (WorldError) is skipped, up to ``max_skips`` in a row."""
        from ssr.world.env import WorldError

        for attempt in range(max_skips + 1):
            index = self.c.trials_started
            self.c.trials_started += 1
            self.trial = TrialLog(index=index, seed=train_seed(self.task, index, self.seed))
            try:
                obs = world.reset(self.trial.seed)
                break
            except WorldError:
                if attempt == max_skips:
                    raise
        self.trial.max_progress = int(obs.progress)
        return obs

    def _log_action(self, prim: str, success: bool, progress: int, slot: int, reward: float) -> None:
        t = self.trial
        t.slots.append(slot)
        t.ids.append(self.replay.n_added - 1)
        t.rewards.append(reward)
        t.max_progress = max(t.max_progress, int(progress))
        if prim == "grasp":
            t.grasps += 1
            t.grasp_ok += success
            self.c.grasps += 1
            self.c.grasp_successes += success
            self.watch.record("grasp", success, self.c.actions)
        else:
            t.places += 1
            t.place_ok += success
            self.c.places += 1
            self.c.place_successes += success
            self.watch.record("place", success, self.c.actions)

    def _close_trial(self, partial: bool, success: bool = False, end_reason: str | None = None) -> None:
        """Give the trial's actions their SPOT trial rewards and, unless partial, log the trial."""
        t = self.trial
        if not t.rewards:
            return
        self.replay.complete_trial(t.slots, t.ids, trial_rewards(t.rewards, self.cfg.discount))
        if partial:
            self.c.partial_trials += 1
        else:
            self.c.trials += 1
            self.c.successes += success
            self.watch.record("trial", success, self.c.actions)
            self.curve.append({
                "trial": t.index, "seed": t.seed, "actions": self.c.actions, "trial_actions": len(t.rewards),
                "success": int(success), "end_reason": end_reason or "", "max_progress": t.max_progress,
                "grasp_rate": t.grasp_ok / t.grasps if t.grasps else float("nan"),
                "place_rate": t.place_ok / t.places if t.places else float("nan"),
                "epsilon": epsilon(self.c.actions, self.cfg.explore_decay), "train_steps": self.c.train_steps,
                "wall_time_s": round(self._clock(), 3)})
        self.trial = TrialLog(index=t.index)
        if self.watch.new_best_trial:
            self.watch.new_best_trial = False
            self.reload_target = {"actions": self.c.actions, "rate": self.watch.best["trial"],
                                  "state_dict": {k: v.detach().cpu().clone() for k, v in self.net.state_dict().items()},
                                  "optim": copy.deepcopy(self.opt.state_dict())}

    def _maybe_reload(self) -> None:
        """The reload rule (module docstring), at the end of a training trial."""
        if not self.cfg.reload_on_decline or self.reload_target is None:
            return
        reasons = self.watch.check(self.c.actions)
        if not reasons:
            return
        counts, upper, target = self.watch.current(), self.watch.upper_bounds(), self.reload_target
        self.net.load_state_dict(target["state_dict"])
        self.opt.load_state_dict(copy.deepcopy(target["optim"]))
        self.watch.after_reload(self.c.actions)
        event = {"actions": self.c.actions, "train_steps": self.c.train_steps, "declined": reasons,
                 "best_low": {k: round(v, 4) for k, v in self.watch.best.items()},
                 "current_high": {k: round(v, 4) for k, v in upper.items()},
                 "current": {k: list(c) for k, c in counts.items()}, "to_actions": target["actions"]}
        self.reloads.append(event)
        if self.curve:
            self.curve[-1]["reload_to"] = target["actions"]

    def _postfix(self) -> dict:
        rates = self.watch.point_rates()

        def rate(kind):
            return f"{rates[kind]:.2f}" if kind in rates else "-"
        return {"eps": f"{epsilon(self.c.actions, self.cfg.explore_decay):.3f}", "trial_sr": rate("trial"),
                "grasp": rate("grasp"), "place": rate("place"), "reloads": len(self.reloads)}

    # ------------------------------------------------------------------ validation and shipping
    def validate(self, state_dict: dict | None = None) -> dict:
        """Greedy success on the validation seeds (profile world, max_trial_actions actions each)."""
        net = self.net
        if state_dict is not None:
            net = QNetwork(self.profile.world, replace(self.cfg, densenet_weights=None)).to(self.device)
            net.load_state_dict(state_dict)
        policy = SpotQPolicy(SpotQEmbedder(net, self.task), self.dilation)
        world = self.world_factory(self.task, self.profile)
        try:
            return evaluate_greedy(policy, world, val_seeds(self.task, self.profile))
        finally:
            world.close()
            self.net.train()

    @staticmethod
    def _rank(result: dict) -> tuple:
        """choose_testing_snapshot's order: higher trial success, then fewer actions (efficiency)."""
        return (result["success_rate"], -result.get("val_actions", result["actions"]))

    def _record_validation(self, result: dict, **extra) -> None:
        """Append a validation (with its Wilson interval) to the sidecar list and the curve."""
        lo, hi = wilson(result["successes"], result["n"])
        self.validations.append({"actions": self.c.actions, "success_rate": result["success_rate"], "n": result["n"],
                                 "ci": [round(lo, 4), round(hi, 4)], "val_actions": result["actions"], **extra})
        if self.curve:
            self.curve[-1].update(val_success=result["success_rate"], val_ci_low=round(lo, 4), val_ci_high=round(hi, 4))

    def _snapshot_eval(self) -> None:
        result = self.validate()
        candidate = {**result, "val_actions": result["actions"], "actions": self.c.actions,
                     "train_steps": self.c.train_steps}
        self._record_validation(result)
        if self.best is None or self._rank(candidate) >= self._rank(self.best):
            self.best = {**candidate,
                         "state_dict": {k: v.detach().cpu().clone() for k, v in self.net.state_dict().items()}}

    def ship(self) -> dict:
        """Validate the final weights (and the best snapshot), write the chosen checkpoint."""
        final = self.validate()
        self._record_validation(final, final=True)
        if self.curve:
            write_curve_csv(self.run_dir / "learning_curve.csv", self.curve)
            plot_curve(self.run_dir / "learning_curve.png", self.curve, self.curve_title)  # with the final point
        chosen, state, selected = final, None, "final"
        if self.best is not None and self._rank(self.best) > self._rank({**final, "val_actions": final["actions"]}):
            chosen, state, selected = self.best, self.best["state_dict"], f"snapshot@{self.best['actions']}"
        payload = spotq_payload(self.net, self.task, self.profile,
                                state if state is not None else {k: v.detach().cpu() for k, v in
                                                                 self.net.state_dict().items()})
        seeds = val_seeds(self.task, self.profile)
        sidecar = {
            "kind": "spotq", "task": self.task, "profile": self.profile.name, "seed": self.seed,
            "train_steps": self.c.train_steps, "annotated_actions": self.c.annotated_actions,
            "actions": self.c.actions, "trials": self.c.trials, "train_successes": self.c.successes,
            "partial_trials": self.c.partial_trials, "wall_time_s": round(self.c.wall_time_s, 2),
            "success_rate": chosen["success_rate"], "success_rate_n": chosen["n"],
            "success_rate_split": "validation", "val_seeds": [seeds[0], seeds[-1]] if seeds else [],
            "val_actions": final["actions"], "final_success_rate": final["success_rate"], "selected": selected,
            "validations": self.validations, "reloads": self.reloads,
            "reload_on_decline": bool(self.cfg.reload_on_decline),
            "grasp_success_rate": self.c.grasp_successes / max(1, self.c.grasps),
            "place_success_rate": self.c.place_successes / max(1, self.c.places),
            "n_parameters": self.net.n_parameters(), "config": asdict(self.profile),
            "make_cmd": pretrain_command(self.task, self.profile.name, self.seed), "commit": git_commit(),
            "torch": torch.__version__,
        }
        return save_checkpoint(self.shipped_path, payload, sidecar)

    # ------------------------------------------------------------------ resume
    def save_resume(self, plot: bool | None = None) -> None:
        """Atomically write the resume state, learning_curve.csv and (if plot; None: when the last
        plot is PLOT_EVERY_S old) learning_curve.png."""
        if plot is None:
            plot = time.monotonic() - getattr(self, "_last_plot", 0.0) >= PLOT_EVERY_S
        if hasattr(self, "_clock"):
            self.c.wall_time_s = self._clock()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        t = self.trial
        state = {
            "format": RESUME_FORMAT, "task": self.task, "seed": self.seed, "profile": self.profile.name,
            "config": asdict(self.profile),
            "net": self.net.state_dict(), "optim": self.opt.state_dict(), "replay": self.replay.state_dict(),
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state(), "python": random.getstate()},
            "counters": asdict(self.c), "curve": self.curve, "best": self.best, "finished": self.finished,
            "validations": self.validations,
            "reload": {"watch": self.watch.state_dict(), "target": self.reload_target, "events": self.reloads},
            "trial": {"index": t.index, "seed": t.seed, "slots": t.slots, "ids": t.ids, "rewards": t.rewards},
        }
        save_state(self.resume_path, state)
        write_curve_csv(self.run_dir / "learning_curve.csv", self.curve)
        if plot:
            plot_curve(self.run_dir / "learning_curve.png", self.curve, self.curve_title)
            self._last_plot = time.monotonic()

    def load_resume(self) -> bool:
        """Restore from ``resume.pt`` if it exists; returns whether it did."""
        if not self.resume_path.exists():
            return False
        state = load_state(self.resume_path)
        self._check_compatible(state)
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["optim"])
        self.replay = ReplayBuffer.from_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        torch.set_rng_state(state["rng"]["torch"])
        random.setstate(state["rng"]["python"])
        names = {f.name for f in fields(Counters)}
        self.c = Counters(**{k: v for k, v in state["counters"].items() if k in names})
        self.curve = list(state["curve"])
        self.best = state["best"]
        self.validations = list(state.get("validations", []))
        self.finished = bool(state["finished"])
        tr = state["trial"]
        self.trial = TrialLog(index=tr["index"], seed=tr["seed"], slots=list(tr["slots"]), ids=list(tr["ids"]),
                              rewards=list(tr["rewards"]))
        self._clock = lambda: self.c.wall_time_s
        reload = state.get("reload")
        if reload is not None:
            self.watch.load_state_dict(reload["watch"])
            self.reload_target, self.reloads = reload["target"], list(reload["events"])
        else:   # a resume file from before the reload rule: a fresh window from here
            self.watch.after_reload(self.c.actions)
        self._close_trial(partial=True)  # the physics of the trial in flight is gone
        return True

    def _check_compatible(self, state: dict) -> None:
        if state.get("format") != RESUME_FORMAT or state.get("task") != self.task \
                or int(state.get("seed", 0)) != self.seed:
            raise ResumeError(f"{self.resume_path} is not a resume file of task {self.task} seed {self.seed}; "
                              "delete it or use another run_dir")
        old, new = state["config"], asdict(self.profile)
        diffs = []
        for section, value in new.items():
            if not isinstance(value, dict):
                continue
            allowed = RESUMABLE_CHANGES.get(section, set())
            if allowed is None:
                continue
            for k, v in value.items():
                if k not in allowed and old.get(section, {}).get(k) != v:
                    diffs.append(f"{section}.{k}: {old.get(section, {}).get(k)!r} -> {v!r}")
        if diffs:
            raise ResumeError(f"cannot resume {self.resume_path}: the config changed ({'; '.join(diffs)}). "
                               f"Delete {self.run_dir} to start over, or restore the old values.")


# ---------------------------------------------------------------------- learning curve files
def write_curve_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CURVE_FIELDS, restval="")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _moving(values: np.ndarray, window: int) -> np.ndarray:
    out = np.full(len(values), np.nan)
    for i in range(len(values)):
        v = values[max(0, i - window + 1):i + 1]
        v = v[~np.isnan(v)]
        out[i] = v.mean() if len(v) else np.nan
    return out


def plot_curve(path: Path, rows: list[dict], title: str, window: int = 20) -> None:
    """PNG: moving trial success, grasp and place success (per-trial rates), epsilon and, where
    rows carry ``val_success`` (validation points), the greedy validation success, all against
    training actions. Rows may lack any of these keys (a validation-only row, older curves)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def series(key: str) -> tuple[np.ndarray, np.ndarray]:
        got = [(r["actions"], r[key]) for r in rows if r.get("actions") not in (None, "")
               and r.get(key) not in (None, "") and np.isfinite(float(r[key]))]
        a = np.array(got, float).reshape(-1, 2)
        return a[:, 0], a[:, 1]

    fig, ax = plt.subplots(figsize=(7, 4))
    for key, label in (("success", "trial success"), ("grasp_rate", "grasp success"),
                       ("place_rate", "place success"), ("epsilon", "epsilon")):
        x, y = series(key)
        if x.size:
            ax.plot(x, y if key == "epsilon" else _moving(y, window), label=label if key == "epsilon"
                    else f"{label} ({window}-trial mean)")
    x, y = series("val_success")
    if x.size:
        ax.plot(x, y, "o-", color="black", lw=1.5, ms=4, label="validation success (greedy)")
        ci = [(r["actions"], r["val_success"], r["val_ci_low"], r["val_ci_high"]) for r in rows
              if r.get("val_ci_low") not in (None, "") and r.get("val_success") not in (None, "")]
        if ci:
            a = np.array(ci, float)
            ax.errorbar(a[:, 0], a[:, 1], yerr=[a[:, 1] - a[:, 2], a[:, 3] - a[:, 1]], fmt="none", ecolor="black",
                        elinewidth=1, capsize=3, label="validation 95% Wilson interval")
    reloads = [float(r["actions"]) for r in rows if r.get("reload_to") not in (None, "")]
    for i, at in enumerate(reloads):
        ax.axvline(at, color="red", ls="--", lw=1, label="reload to best snapshot" if i == 0 else None)
    ax.set_xlabel("training actions")
    ax.set_ylabel("rate (fraction of trials / actions)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def pretrain(task: str, profile: Profile, **kwargs) -> dict:
    """Train (or resume) and ship one task; returns the sidecar. kwargs go to SpotQTrainer."""
    return SpotQTrainer(task, profile, **kwargs).run()
