"""One trial: one policy, one seeded initial scene, one MCAP record.

The scene is a function of (fold, trial index) only: ``trial_seed`` gives every method, env and
policy seed the same start. The record is written under a temporary name and renamed when the
trial is complete; its metadata carries the trial's fingerprint (``ssr.harness.fingerprint``).
"""
from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

from ssr.core.config import TASKS, EnvCfg, Profile
from ssr.harness.quiet import pybullet_quiet, sigint_deferred
from ssr.methods.protocol import Policy
from ssr.records import RunLayout, TrialRow, TrialWriter

with pybullet_quiet():  # pybullet's import banner
    from ssr.world import tasks
    from ssr.world.boxes import scene_boxes
    from ssr.world.env import BlockWorld

MAX_TRIALS = 1000  # trial indices 0..999: fold f's scenes are seed_base + 1000 f + [0, 1000)


def trial_seed(profile: Profile, fold: str, trial: int) -> int:
    """Seed of the initial scene for a fold's trial: the same for every method, env and policy seed.

    Folds own disjoint blocks of :data:`MAX_TRIALS` seeds, so a trial index outside
    ``0..MAX_TRIALS-1`` (which would reuse another fold's scenes) raises ValueError."""
    if not 0 <= int(trial) < MAX_TRIALS:
        raise ValueError(f"trial index {trial} is outside 0..{MAX_TRIALS - 1}: fold {fold}'s scenes are "
                         f"seed_base + {MAX_TRIALS} * fold + trial, so it would reuse another fold's scenes")
    return profile.eval.seed_base + MAX_TRIALS * TASKS.index(fold) + int(trial)


def trial_path(out: str | Path, method: str, fold: str, trial: int, env: str = "sim", policy_seed: int = 0) -> Path:
    """OUT/<method>/<fold>/s<policy_seed>/[<env>/]trial_NNN.mcap: :class:`ssr.records.RunLayout`."""
    return RunLayout(method, fold, policy_seed, env, trial).path(out)


def had_reversal(task: str, progress: list[int]) -> bool:
    """Any drop of progress from one reading to the next, the initial one included (a trial may
    start above progress 1, and a first action that undoes it is a reversal); analysis/loading.py derives
    the same from progress_seq and initial_progress. For unstack a drop is a block put back on the
    tower (a topple is a rise); its recovery is undefined anyway (analysis.metrics.NO_RECOVERY_TASKS)."""
    return any(tasks.is_reversal(a, b) for a, b in zip(progress[:-1], progress[1:]))


def run_trial(method: str, policy: Policy, fold: str, trial: int, profile: Profile, env_cfg: EnvCfg,
              path: str | Path, config: dict | None = None, *, policy_seed: int = 0,
              fingerprint: dict | None = None) -> dict:
    """Run ``policy`` on fold ``fold``'s trial ``trial`` and write ``path``; returns the summary row
    (a :class:`ssr.records.TrialRow` as a dict).

    fingerprint: ``{"sha256": hex, "inputs": dict}`` (``ssr.harness.fingerprint``), stored as the record's
    ``fingerprint`` metadata and as ``fingerprint`` in the summary."""
    seed = trial_seed(profile, fold, trial)
    with pybullet_quiet(), sigint_deferred():  # pybullet's "argv[0]=" on connect; no half-made client
        world = BlockWorld(fold, profile, env_cfg)
    t_start = time.perf_counter()
    torch = sys.modules.get("torch")
    try:
        obs = world.reset(seed)
        policy.reset({"seed": seed, "trial": trial, "fold": fold, "world": world})
        meta = {"trial": {"method": method, "fold": fold, "task": fold, "env": env_cfg.name, "trial": trial,
                          "seed": seed, "policy_seed": int(policy_seed), "profile": profile.name,
                          "initial_poses": world.block_poses().tolist(), "redraws": world.redraws},
                "config": config or {"profile": asdict(profile), "env": asdict(env_cfg)},
                "provenance": {"checkpoints": dict(policy.checkpoint_hashes), "demos": dict(policy.demo_hashes),
                               "torch_threads": torch.get_num_threads() if torch else None}}
        if fingerprint is not None:
            meta["fingerprint"] = fingerprint
        progress = [obs.progress]
        tied = decided = 0          # SSR decisions, and those with more than one pair at the minimum
        with TrialWriter(path, meta) as rec:
            step, res = 0, None
            while res is None or not res.done:
                rec.log_observation(step, obs.color, obs.height)
                rec.log_scene(step, scene_boxes(world.scene))
                t0 = time.perf_counter()
                action, decision = policy.act(obs)
                t_decide = time.perf_counter() - t0
                decision = {k: v for k, v in decision.items() if k != "step"}
                if "n_tied" in decision:
                    decided += 1
                    tied += int(decision["n_tied"]) > 1
                rec.log_decision(step, decision)
                prev = obs.progress
                res = world.step(action)
                progress.append(res.progress)
                rec.log_step(step, {"action": action.to_dict(), "primitive": action.primitive,
                                    "progress_before": prev, "progress_after": res.progress,
                                    "grasp_success": res.grasp_success, "place_success": res.place_success,
                                    "reversal": res.reversal, "transition": res.transition,
                                    "changed": res.changed, "no_change_run": res.no_change_run,
                                    "end_reason": res.end_reason,
                                    "timings": {"decision_s": t_decide, **res.timings}})
                obs, step = res.obs, step + 1
            rec.log_observation(step, obs.color, obs.height)
            rec.log_scene(step, scene_boxes(world.scene))
            seq = progress[1:]
            summary = TrialRow(method=method, fold=fold, task=fold, env=env_cfg.name, trial=int(trial),
                               seed=seed, policy_seed=int(policy_seed), success=bool(res.success),
                               n_actions=world.n_actions, ideal_actions=tasks.TASK_SPECS[fold].ideal_actions,
                               max_progress=int(max(progress)),
                               progress_seq=seq, had_reversal=had_reversal(fold, progress),
                               train_steps=int(policy.train_steps),
                               annotated_actions=int(policy.annotated_actions),
                               initial_progress=progress[0], end_reason=res.end_reason,
                               redraws=world.redraws, tied_decisions=tied, pair_decisions=decided,
                               profile=profile.name, wall_s=time.perf_counter() - t_start,
                               path=RunLayout(method, fold, policy_seed, env_cfg.name, trial).rel.as_posix(),
                               fingerprint=(fingerprint or {}).get("sha256"),
                               config=(fingerprint or {}).get("config")).to_dict()
            rec.log_summary(summary)
        return summary
    finally:
        world.close()

