"""Finding a method by name: the project's registry, a builder named in the method's yaml, or an
installed package's entry point (``docs/own_method.md``).

A method is resolved in this order:

1. ``target`` given (the ``_target_`` key of ``conf/method/<name>.yaml`` or of a yaml in the
   user's own config folder, passed with ``hydra.searchpath=[file://DIR]``): ``module.attribute``
   or ``module:attribute``, imported in every process that builds the policy, so it works the
   same under every launcher.
2. The project's registry (:data:`ssr.methods.METHODS`).
3. An entry point named ``name`` in the group :data:`ENTRY_POINT_GROUP` of an installed package
   (``[project.entry-points."ssr.methods"]`` in its ``pyproject.toml``); such a method needs no
   yaml: ``ssr.sweep`` adds ``method=<name>`` with the options dataclass's defaults.

The object found is a :class:`~ssr.methods.MethodSpec`, or a builder
``build(fold, profile, env_cfg, policy_seed, options) -> Policy`` whose ``options`` parameter is
annotated with its options dataclass (a subclass of :class:`ssr.methods.options.MethodOptions`;
none means the method takes no options). A builder is a learned method unless it has
``learned = False`` as an attribute.
"""
from __future__ import annotations

import importlib
import inspect
import typing
from dataclasses import is_dataclass
from importlib.metadata import entry_points
from typing import Any

from ssr.methods.options import MethodOptions

ENTRY_POINT_GROUP = "ssr.methods"


class MethodError(ValueError):
    """A method that cannot be found or loaded (one line, naming what to install or fix)."""


def entry_point_methods() -> dict[str, str]:
    """{name: "module:attribute"} of the installed packages' ``ssr.methods`` entry points."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def _import(target: str, method: str) -> Any:
    module, sep, attr = target.partition(":")
    if not sep:
        module, _, attr = target.rpartition(".")
    if not module or not attr:
        raise MethodError(f"method {method}: _target_={target!r} must name module.attribute "
                          "(e.g. my_pkg.my_method.build)")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        package = (e.name or module).split(".")[0]
        raise MethodError(f"method {method}: cannot import {module} (no module named {e.name!r}); install the "
                          f"package that provides {package!r} (pip install -e <its folder>) or put it on "
                          "PYTHONPATH") from None
    except Exception as e:  # an import-time error in the user's module
        raise MethodError(f"method {method}: importing {module} failed ({type(e).__name__}: {e})") from None
    try:
        return getattr(mod, attr)
    except AttributeError:
        raise MethodError(f"method {method}: {module} has no attribute {attr!r} (from _target_={target})") from None


def as_spec(obj: Any, method: str, where: str):
    """``obj`` (a MethodSpec or an annotated builder) as a MethodSpec; MethodError otherwise."""
    from ssr.methods import MethodSpec

    if isinstance(obj, MethodSpec):
        return obj
    if not callable(obj):
        raise MethodError(f"method {method}: {where} is a {type(obj).__name__}, not a builder or an "
                          "ssr.methods.MethodSpec")
    try:
        params = list(inspect.signature(obj).parameters.values())
    except (TypeError, ValueError):
        params = []
    options: type = MethodOptions
    if len(params) >= 5:
        annotated = params[4].annotation is not inspect.Parameter.empty
        hint = typing.get_type_hints(obj).get(params[4].name) if annotated else None
        if hint is not None:
            if not (isinstance(hint, type) and is_dataclass(hint) and issubclass(hint, MethodOptions)):
                raise MethodError(f"method {method}: the options parameter of {where} is annotated {hint!r}; "
                                  "annotate it with a dataclass that subclasses ssr.methods.options.MethodOptions")
            options = hint
    elif params and not any(p.kind == p.VAR_POSITIONAL for p in params):
        raise MethodError(f"method {method}: {where} takes {len(params)} argument(s); a builder takes "
                          "(fold, profile, env_cfg, policy_seed, options)")
    return MethodSpec(obj, options, learned=bool(getattr(obj, "learned", True)))


def find_spec(name: str, target: str | None = None):
    """The MethodSpec of method ``name`` (module docstring); MethodError when none is found."""
    from ssr.methods import METHODS

    if target:
        return as_spec(_import(str(target), name), name, f"_target_={target}")
    if name in METHODS:
        return METHODS[name]
    found = entry_point_methods()
    if name in found:
        return as_spec(_import(found[name], name), name, f"entry point {name} = {found[name]}")
    valid = list(METHODS) + sorted(found)
    raise MethodError(f"unknown method {name!r}; valid: {', '.join(valid)} (or a conf/method/{name}.yaml with a "
                      "_target_ in a folder given by hydra.searchpath=[file://DIR]; docs/own_method.md)")
