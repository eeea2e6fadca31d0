"""Trial fingerprints: one sha256 over everything that decides a trial (docs/architecture.md, "Records").

The *inputs* of a trial are a JSON-able dict:

- ``method``: ``{"name", "options"}`` as resolved by the sweep, less the options of
  :data:`OMITTED_AT_DEFAULT` that hold their default;
- ``policy_seed``: the training seed of every learned checkpoint the method uses;
- ``profile`` and ``env``: the resolved dataclasses (``dataclasses.asdict``);
- ``fold``, ``trial`` and ``trial_seed`` (the seeded initial scene);
- ``checkpoints`` and ``demos``: {name: sha256} of the files the policy loaded;
- ``method.target``: the builder a method from outside the project names (its yaml's
  ``_target_``), only when set;
- ``files``: {``options.<key>``: sha256} of every option value that names an existing file, only
  when there is one (``ssr.harness.jobs.option_files``).

Left out, because they cannot change what happens in a trial: :data:`NOT_DECIDING` (the folder
of a profile's checkpoints, whose files enter by sha256; how many trials a profile runs by
default, checkpoint-save intervals, training thread counts, and SSR's on-disk ASE cache
directory), and everything outside the dict (torch threads, progress bars,
``out=``, ``trials=``, ``first_trial=``, launchers, the git commit; the record's ``provenance``
keeps the commit and the thread count). The trial's result itself is determined by the inputs
and the code.

``fingerprint(inputs)`` is the sha256 of the canonical JSON (sorted keys, no spaces). A record
stores the inputs in its ``fingerprint`` metadata and the hash in its summary row, so a resume
can name the keys that differ (:func:`diff`).
"""
from __future__ import annotations

import hashlib
import json
from typing import Any, Mapping

FORMAT = 1
# Built-in options added after trials were first recorded, with the value that reproduces the
# earlier behaviour: left out of the inputs while they hold it, so the trials made before the
# option existed keep their fingerprints. The path options (spot_q's checkpoint, SSR's embedders)
# are among them; when set, the path is in the options and the file's sha256 in ``files``.
OMITTED_AT_DEFAULT: dict[str, Any] = {
    "checkpoint": None, "embedders": None,
    # SSR's original-code switches and its demo set (issue 21)
    "original_code": False, "demo_history": "real", "drop_unstack_grasp": False,
    "rematch_rotations": "all", "demo_set": None,
}
NOT_DECIDING = ("profile.checkpoints", "profile.eval.trials", "profile.spotq.checkpoint_every_s",
                "profile.spotq.threads", "profile.transporter.checkpoint_every_s", "profile.transporter.threads",
                "method.options.cache_dir")


def _at_omitted_default(key: str, value: Any) -> bool:
    """Whether an option holds its :data:`OMITTED_AT_DEFAULT` value (of the same type: 0 is not False)."""
    default = OMITTED_AT_DEFAULT.get(key, ...)
    return default is not ... and type(value) is type(default) and value == default


def _drop(tree: dict, dotted: str) -> None:
    *parents, leaf = dotted.split(".")
    node = tree
    for key in parents:
        node = node.get(key)
        if not isinstance(node, dict):
            return
    node.pop(leaf, None)


def trial_inputs(*, method: str, options: Mapping[str, Any], policy_seed: int, profile: Mapping[str, Any],
                 env: Mapping[str, Any], fold: str, trial: int, trial_seed: int,
                 checkpoints: Mapping[str, str], demos: Mapping[str, str], target: str | None = None,
                 files: Mapping[str, str] | None = None) -> dict:
    """The fingerprint inputs of one trial (module docstring), with :data:`NOT_DECIDING` removed."""
    from ssr.records import to_jsonable

    options = {k: v for k, v in options.items() if not _at_omitted_default(k, v)}
    spec = {"name": method, "options": options, **({"target": target} if target else {})}
    tree = to_jsonable({"format": FORMAT, "method": spec,
                        "policy_seed": int(policy_seed), "profile": dict(profile), "env": dict(env),
                        "fold": fold, "trial": int(trial), "trial_seed": int(trial_seed),
                        "checkpoints": dict(checkpoints), "demos": dict(demos),
                        **({"files": dict(files)} if files else {})})
    for dotted in NOT_DECIDING:
        _drop(tree, dotted)
    return tree


def config_fingerprint(inputs: Mapping[str, Any]) -> str:
    """sha256 of a trial's inputs without ``trial`` and ``trial_seed``: the same for every trial
    made with one config (the summary's ``config``; tables flag a cell that holds two)."""
    return fingerprint({k: v for k, v in inputs.items() if k not in ("trial", "trial_seed")})


def fingerprint(inputs: Mapping[str, Any]) -> str:
    """sha256 (hex) of the canonical JSON of ``inputs``."""
    text = json.dumps(inputs, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; lists stay values."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return text[:12] + "..." if isinstance(value, str) and len(value) == 64 else text  # sha256s


def diff(old: Mapping[str, Any] | None, new: Mapping[str, Any], limit: int = 4) -> str:
    """The keys that differ between two input dicts, e.g. ``profile.world.friction 0.5 -> 0.7``."""
    if not old:
        return "the record has no fingerprint (written before fingerprints existed)"
    a, b = flatten(old), flatten(new)
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "<none>") != b.get(k, "<none>"))
    shown = [f"{k} {_short(a.get(k, '<none>'))} -> {_short(b.get(k, '<none>'))}" for k in keys[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(shown) + more if keys else "same inputs, different hash (fingerprint format changed)"
