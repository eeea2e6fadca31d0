"""Method registry: name -> :class:`MethodSpec`, a builder and the dataclass of its options.

:func:`build_method` returns a policy that satisfies :class:`ssr.methods.protocol.Policy`:
``reset(trial_info)``, ``act(obs) -> (Action, decision dict)``, the costs ``train_steps`` and
``annotated_actions`` that Table 4 reports, and the ``checkpoint_hashes`` and ``demo_hashes`` that
enter each trial's fingerprint. A method's ``method.options`` are typed by its options dataclass
(``ssr.methods.options``). A new method is one ``conf/method/<name>.yaml`` plus one builder and
its options dataclass, registered here.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Callable, Iterable, Mapping

from ssr.core.config import ORIGINAL_TASK_ORDER, TASKS, EnvCfg, Profile, check_task
from ssr.methods.options import MethodOptions, check_keys, typed_options
from ssr.methods.protocol import Policy
from ssr.methods.see_spot_run.options import MatchOptions, SSRFinetunedOptions, SSROptions


def other_tasks(fold: str) -> list[str]:
    """SSR's embedding functions for a fold: the other three tasks, in the original's order."""
    return [t for t in ORIGINAL_TASK_ORDER if t != check_task(fold)]


def load_embedders(fold: str, profile: Profile, policy_seed: int = 0):
    from ssr.methods.spotq.policy import load_spotq

    return [load_spotq(t, profile.name, seed=policy_seed) for t in other_tasks(fold)]


def _place_dilation(task: str):
    from ssr.world.tasks import TASK_SPECS

    return TASK_SPECS[task].place_dilation_m


Builder = Callable[[str, Profile, EnvCfg, int, Any], Policy]


def _ssr_policy(mode: str, fold: str, profile: Profile, embedders: list, demos: list, train_steps: int,
                options: dict) -> Policy:
    """SSR over ``embedders`` and the fold's ``demos``; its annotated actions are the demos'."""
    from ssr.methods.see_spot_run.policy import SSRPolicy

    return SSRPolicy(embedders, demos, mode, _place_dilation(fold), profile.world.n_rotations,
                     profile.world.heightmap_px, **options, train_steps=train_steps,
                     annotated_actions=sum(d.annotated_actions for d in demos))


def _ssr(mode: str) -> Builder:
    def build(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: SSROptions) -> Policy:
        from ssr.records.demos import load_demos

        demos = load_demos(fold, profile.name, profile.eval.n_demos)
        # train_steps 0: no training on the test task (the paper's convention)
        return _ssr_policy(mode, fold, profile, load_embedders(fold, profile, policy_seed), demos, 0, asdict(options))
    return build


def _ssr_ft(mode: str) -> Builder:
    def build(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: SSRFinetunedOptions) -> Policy:
        from ssr.core.checkpoints import sha256_file
        from ssr.methods.spotq.finetune import load_finetuned
        from ssr.records.demos import demo_path, load_demos

        n = profile.eval.n_demos
        demos = load_demos(fold, profile.name, n)
        shas = [sha256_file(demo_path(fold, profile.name, i)) for i in range(n)]
        embedders = [load_finetuned(b, fold, profile.name, options.checkpoint_dir, policy_seed, options.finetune, shas)
                     for b in other_tasks(fold)]
        match = {f.name: getattr(options, f.name) for f in fields(MatchOptions)}
        # train_steps: the fine-tuning steps on the fold's demos
        return _ssr_policy(mode, fold, profile, embedders, demos, sum(e.train_steps for e in embedders), match)
    return build


def _spot_q(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: MethodOptions) -> Policy:
    from ssr.methods.spotq.policy import SpotQPolicy, load_spotq

    return SpotQPolicy(load_spotq(fold, profile.name, seed=policy_seed), _place_dilation(fold))


def _transporter(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: MethodOptions) -> Policy:
    from ssr.methods.transporter.agent import build_transporter

    return build_transporter(fold, profile, seed=policy_seed)


def _oracle(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: MethodOptions) -> Policy:
    from ssr.methods.scripted import OraclePolicy

    return OraclePolicy(fold)


def _random(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: MethodOptions) -> Policy:
    from ssr.methods.scripted import RandomPolicy

    return RandomPolicy(profile)


@dataclass(frozen=True)
class MethodSpec:
    """A registered method.

    build(fold, profile, env_cfg, policy_seed, options) -> Policy, where ``options`` is an instance
      of ``options``: the dataclass of the method's ``method.options`` (``conf/method/<name>.yaml``
      lists the same keys with the same defaults).
    learned: False for a method without learned checkpoints: policy_seed changes nothing, so a
      sweep over seeds runs it once (at policy_seed=0) instead of counting one run three times as
      three training seeds.
    """

    build: Builder
    options: type[MethodOptions] = MethodOptions
    learned: bool = True


METHODS: dict[str, MethodSpec] = {
    "ssr_ccd": MethodSpec(_ssr("ccd"), SSROptions),
    "ssr_l2cd": MethodSpec(_ssr("l2cd"), SSROptions),
    "ssr_ccd_ft": MethodSpec(_ssr_ft("ccd"), SSRFinetunedOptions),
    "ssr_l2cd_ft": MethodSpec(_ssr_ft("l2cd"), SSRFinetunedOptions),
    "spot_q": MethodSpec(_spot_q),
    "transporter": MethodSpec(_transporter),
    "oracle": MethodSpec(_oracle, learned=False),
    "random": MethodSpec(_random, learned=False),
}
UNLEARNED = frozenset(name for name, spec in METHODS.items() if not spec.learned)


def check_method(name: str) -> str:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    return name


def check_option_keys(name: str, keys: Iterable[str]) -> None:
    """OptionsError (``ssr.methods.options``) for the first of ``keys`` that method ``name`` does not take."""
    check_keys(name, METHODS[check_method(name)].options, keys)


def method_options(name: str, values: Mapping[str, Any] | None = None) -> MethodOptions:
    """``values`` (``method.options``) as method ``name``'s options dataclass, defaults filled in;
    OptionsError names a key it lacks or a value of the wrong type."""
    return typed_options(name, METHODS[check_method(name)].options, values)


def build_method(name: str, fold: str, profile: Profile, env_cfg: EnvCfg | None = None, policy_seed: int = 0,
                 **options) -> Policy:
    """Build a policy for ``fold`` (the held-out test task) with the method's ``options`` (checked by
    :func:`method_options`). ``policy_seed`` picks the training seed of every learned checkpoint the
    method uses. Missing checkpoints/demos raise with the command that makes them."""
    check_method(name)
    check_task(fold)
    policy = METHODS[name].build(fold, profile, env_cfg or EnvCfg(), int(policy_seed), method_options(name, options))
    if not isinstance(policy, Policy):
        raise TypeError(f"method {name}'s builder returned {type(policy).__name__}, "
                        "which is not an ssr.methods.protocol.Policy "
                        "(reset, act, train_steps, annotated_actions, checkpoint_hashes, demo_hashes)")
    return policy


__all__ = ["METHODS", "TASKS", "UNLEARNED", "MethodSpec", "Policy", "build_method", "check_method", "check_option_keys",
           "load_embedders", "method_options", "other_tasks"]
