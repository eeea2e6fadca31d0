"""Method registry: name -> builder(fold, profile, env_cfg) -> policy.

A policy has ``reset(trial_info)``, ``act(obs) -> (Action, decision dict)`` and the cost
attributes ``train_steps`` and ``annotated_actions`` that Table 4 reports. A new method is one
``conf/method/<name>.yaml`` plus one builder registered here.
"""
from __future__ import annotations

from typing import Callable

from ssr.core.config import TASKS, EnvCfg, Profile, check_task


def other_tasks(fold: str) -> list[str]:
    """SSR's embedding functions for a fold: the other three tasks, in the original's order."""
    return [t for t in ("row", "stack", "unstack", "vertical_square") if t != check_task(fold)]


def load_embedders(fold: str, profile: Profile, policy_seed: int = 0):
    from ssr.methods.spotq.policy import load_spotq

    return [load_spotq(t, profile.name, seed=policy_seed) for t in other_tasks(fold)]


def _place_dilation(task: str):
    from ssr.world.tasks import TASK_INFO

    return TASK_INFO[task].place_dilation_m


def _ssr(mode: str):
    def build(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int = 0, **opts):
        from ssr.records.demos import load_demos
        from ssr.methods.see_spot_run.policy import SSRPolicy

        demos = load_demos(fold, profile.name, profile.eval.n_demos)
        policy = SSRPolicy(load_embedders(fold, profile, policy_seed), demos, mode, _place_dilation(fold),
                           profile.world.n_rotations, profile.world.heightmap_px, **opts)
        policy.train_steps = 0  # no training on the test task (the paper's convention)
        policy.annotated_actions = sum(d.annotated_actions for d in demos)
        return policy
    return build


def _ssr_ft(mode: str):
    def build(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int = 0, finetune: str = "all",
              checkpoint_dir=None, **opts):
        from ssr.core.checkpoints import sha256_file
        from ssr.records.demos import demo_path, load_demos
        from ssr.methods.see_spot_run.policy import SSRPolicy
        from ssr.methods.spotq.finetune import load_finetuned

        n = profile.eval.n_demos
        demos = load_demos(fold, profile.name, n)
        shas = [sha256_file(demo_path(fold, profile.name, i)) for i in range(n)]
        embedders = [load_finetuned(b, fold, profile.name, checkpoint_dir, policy_seed, finetune, shas)
                     for b in other_tasks(fold)]
        policy = SSRPolicy(embedders, demos, mode, _place_dilation(fold), profile.world.n_rotations,
                           profile.world.heightmap_px, **opts)
        policy.train_steps = sum(e.train_steps for e in embedders)  # fine-tuning steps on the fold's demos
        policy.annotated_actions = sum(d.annotated_actions for d in demos)
        return policy
    return build


def _spot_q(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int = 0, **opts):
    from ssr.methods.spotq.policy import SpotQPolicy, load_spotq

    emb = load_spotq(fold, profile.name, seed=policy_seed)
    policy = SpotQPolicy(emb, _place_dilation(fold))
    policy.train_steps = int(emb.train_steps)
    policy.annotated_actions = int(emb.annotated_actions)
    return policy


def _transporter(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int = 0, **opts):
    from ssr.methods.transporter.agent import build_transporter

    return build_transporter(fold, profile, seed=policy_seed, **opts)


def _oracle(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int = 0, **opts):
    from ssr.methods.scripted import OraclePolicy

    return OraclePolicy(fold)


def _random(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int = 0, **opts):
    from ssr.methods.scripted import RandomPolicy

    return RandomPolicy(profile)


METHODS: dict[str, Callable] = {
    "ssr_ccd": _ssr("ccd"),
    "ssr_l2cd": _ssr("l2cd"),
    "ssr_ccd_ft": _ssr_ft("ccd"),
    "ssr_l2cd_ft": _ssr_ft("l2cd"),
    "spot_q": _spot_q,
    "transporter": _transporter,
    "oracle": _oracle,
    "random": _random,
}


# Methods with no learned checkpoint: policy_seed changes nothing, so a sweep over seeds runs them
# once (at policy_seed=0) instead of counting one run three times as three training seeds.
UNLEARNED = frozenset({"oracle", "random"})


def check_method(name: str) -> str:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    return name


def build_method(name: str, fold: str, profile: Profile, env_cfg: EnvCfg | None = None, policy_seed: int = 0,
                 **opts):
    """Build a policy for ``fold`` (the held-out test task). ``policy_seed`` picks the training seed of
    every learned checkpoint the method uses. Missing checkpoints/demos raise with the command that
    makes them."""
    check_method(name)
    check_task(fold)
    return METHODS[name](fold, profile, env_cfg or EnvCfg(), policy_seed=int(policy_seed), **opts)


__all__ = ["METHODS", "TASKS", "UNLEARNED", "build_method", "check_method", "load_embedders", "other_tasks"]
