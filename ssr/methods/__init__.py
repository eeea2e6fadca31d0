"""Method registry: name -> :class:`MethodSpec`, a builder and the dataclass of its options.

:func:`build_method` returns a policy that satisfies :class:`ssr.methods.protocol.Policy`:
``reset(trial_info)``, ``act(obs) -> (Action, decision dict)``, the costs ``train_steps`` and
``annotated_actions`` that Table 4 reports, and the ``checkpoint_hashes`` and ``demo_hashes`` that
enter each trial's fingerprint. A method's ``method.options`` are typed by its options dataclass
(``ssr.methods.options``). A new method of the project is one ``conf/method/<name>.yaml`` plus one
builder and its options dataclass, registered here; a method from outside the project names its
builder in its own yaml (``_target_``) or in a package entry point (``ssr.methods.lookup``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Callable, Iterable, Mapping, Sequence

from ssr.core.config import ORIGINAL_TASK_ORDER, TASKS, EnvCfg, Profile, check_task
from ssr.methods.options import CheckpointOptions, MethodOptions, check_keys, typed_options
from ssr.methods.protocol import Policy
from ssr.methods.see_spot_run.options import MatchOptions, SSRFinetunedOptions, SSROptions


def other_tasks(fold: str) -> list[str]:
    """SSR's embedding functions for a fold: the other three tasks, in the original's order."""
    return [t for t in ORIGINAL_TASK_ORDER if t != check_task(fold)]


def load_embedders(fold: str, profile: Profile, policy_seed: int = 0, paths: Sequence[str] | None = None):
    """SSR's embedding functions: the other three tasks' shipped SPOT-Q policies at ``policy_seed``,
    or the checkpoint files ``paths`` (each sha256-checked, and none trained on ``fold`` itself:
    the test task's own policy would break leave-one-out)."""
    from ssr.core.checkpoints import CheckpointError
    from ssr.methods.spotq.policy import load_spotq, load_spotq_file

    if not paths:
        return [load_spotq(t, profile.name, seed=policy_seed, world=profile.world,
                           folder=profile.checkpoint_folder) for t in other_tasks(fold)]
    embedders = [load_spotq_file(p, expect_world=profile.world, expect={"kind": "spotq"}) for p in paths]
    own = [p for p, e in zip(paths, embedders) if e.name == fold]
    if own:
        raise CheckpointError(f"method.options.embedders: {own[0]} is a {fold} policy, the fold's own task; "
                              "SSR embeds with policies of other tasks only (leave-one-out)")
    return embedders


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
        from ssr.records.demos import demo_set_root, load_demos

        demos = load_demos(fold, profile.name, profile.eval.n_demos, demo_set_root(options.demo_set),
                           px=profile.world.heightmap_px)
        # train_steps 0: no training on the test task (the paper's convention)
        embedders = load_embedders(fold, profile, policy_seed, options.embedders)
        match = {k: v for k, v in asdict(options).items() if k not in ("embedders", "demo_set")}
        return _ssr_policy(mode, fold, profile, embedders, demos, 0, match)
    return build


def _ssr_ft(mode: str) -> Builder:
    def build(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: SSRFinetunedOptions) -> Policy:
        from ssr.core.checkpoints import sha256_file
        from ssr.methods.spotq.finetune import load_finetuned
        from ssr.records.demos import demo_path, demo_set_root, load_demos

        n, root = profile.eval.n_demos, demo_set_root(options.demo_set)
        demos = load_demos(fold, profile.name, n, root, px=profile.world.heightmap_px)
        shas = [sha256_file(demo_path(fold, profile.name, i, root)) for i in range(n)]
        embedders = [load_finetuned(b, fold, profile.name, options.checkpoint_dir, policy_seed, options.finetune, shas,
                                     folder=profile.checkpoint_folder)
                     for b in other_tasks(fold)]
        match = {f.name: getattr(options, f.name) for f in fields(MatchOptions) if f.name != "demo_set"}
        # train_steps: the fine-tuning steps on the fold's demos
        return _ssr_policy(mode, fold, profile, embedders, demos, sum(e.train_steps for e in embedders), match)
    return build


def _spot_q(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int, options: CheckpointOptions) -> Policy:
    """The fold's own shipped policy, or ``options.checkpoint`` (which must be a policy of the fold's task)."""
    from ssr.methods.spotq.policy import SpotQPolicy, load_spotq, load_spotq_file

    if options.checkpoint:
        embedder = load_spotq_file(options.checkpoint, expect_world=profile.world,
                                   expect={"kind": "spotq", "task": fold})
    else:
        embedder = load_spotq(fold, profile.name, seed=policy_seed, world=profile.world,
                              folder=profile.checkpoint_folder)
    return SpotQPolicy(embedder, _place_dilation(fold))


def _transporter(fold: str, profile: Profile, env_cfg: EnvCfg, policy_seed: int,
                 options: CheckpointOptions) -> Policy:
    from ssr.methods.transporter.agent import build_transporter

    return build_transporter(fold, profile, seed=policy_seed, checkpoint=options.checkpoint or None)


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
    "spot_q": MethodSpec(_spot_q, CheckpointOptions),
    "transporter": MethodSpec(_transporter, CheckpointOptions),
    "oracle": MethodSpec(_oracle, learned=False),
    "random": MethodSpec(_random, learned=False),
}
UNLEARNED = frozenset(name for name, spec in METHODS.items() if not spec.learned)


def method_spec(name: str, target: str | None = None) -> MethodSpec:
    """The MethodSpec of ``name``: the registry's, the one ``target`` names (a method yaml's
    ``_target_``) or an installed package's entry point (``ssr.methods.lookup``); MethodError
    (a ValueError, one line) when none is found."""
    from ssr.methods.lookup import find_spec

    return find_spec(name, target)


def check_method(name: str, target: str | None = None) -> str:
    method_spec(name, target)
    return name


def check_option_keys(name: str, keys: Iterable[str], target: str | None = None) -> None:
    """OptionsError (``ssr.methods.options``) for the first of ``keys`` that method ``name`` does not take."""
    check_keys(name, method_spec(name, target).options, keys)


def method_options(name: str, values: Mapping[str, Any] | None = None, target: str | None = None) -> MethodOptions:
    """``values`` (``method.options``) as method ``name``'s options dataclass, defaults filled in;
    OptionsError names a key it lacks or a value of the wrong type."""
    return typed_options(name, method_spec(name, target).options, values)


def build_method(name: str, fold: str, profile: Profile, env_cfg: EnvCfg | None = None, policy_seed: int = 0,
                 target: str | None = None, **options) -> Policy:
    """Build a policy for ``fold`` (the held-out test task) with the method's ``options`` (checked by
    :func:`method_options`). ``policy_seed`` picks the training seed of every learned checkpoint the
    method uses; ``target`` is the method yaml's ``_target_`` (None: registry or entry point).
    Missing checkpoints/demos raise with the command that makes them."""
    spec = method_spec(name, target)
    check_task(fold)
    typed = typed_options(name, spec.options, options)
    policy = spec.build(fold, profile, env_cfg or EnvCfg(), int(policy_seed), typed)
    if not isinstance(policy, Policy):
        raise TypeError(f"method {name}'s builder returned {type(policy).__name__}, "
                        "which is not an ssr.methods.protocol.Policy "
                        "(reset, act, train_steps, annotated_actions, checkpoint_hashes, demo_hashes)")
    return policy


__all__ = ["METHODS", "TASKS", "UNLEARNED", "MethodSpec", "Policy", "build_method", "check_method", "check_option_keys",
           "load_embedders", "method_options", "method_spec", "other_tasks"]
