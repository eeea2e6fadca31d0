"""Typed method options: each method declares its ``method.options`` as a dataclass.

``conf/method/<name>.yaml`` lists the same keys with the same defaults (``tests/test_methods.py``
holds the two together, so the options a trial's fingerprint records are what they were before
they were typed). Values are checked as OmegaConf checks the profiles (``ssr.core.config``): a key
the dataclass lacks, a value of the wrong type, or a value outside a field's :func:`choice`
raises :class:`OptionsError`, one line naming the key and what is valid; so does a value that the
dataclass's own :meth:`MethodOptions.check` refuses, or one outside the range a field declares
with ``ssr.core.config.bounded``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Iterable, Mapping, Optional, Sequence

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ssr.core.config import check_ranges


class OptionsError(ValueError):
    """A ``method.options`` key or value the method does not take (one line)."""


@dataclass
class MethodOptions:
    """The base of every method's options; a method without options takes it as it is."""

    def check(self) -> None:
        """Raise ValueError (one line, naming the option) for values the method cannot use; called
        with the typed values before any job starts. Override it for range checks."""


@dataclass
class CheckpointOptions(MethodOptions):
    """A method that evaluates one checkpoint file given by path instead of the shipped one."""

    checkpoint: Optional[str] = None   # default: the method's shipped checkpoint at policy_seed


def choice(default: str, choices: Sequence[str]) -> Any:
    """A str field whose value must be one of ``choices``."""
    return field(default=default, metadata={"choices": tuple(choices)})


def check_keys(method: str, schema: type, keys: Iterable[str]) -> None:
    """OptionsError for the first of ``keys`` that ``schema`` (``method``'s options) lacks."""
    valid = [f.name for f in fields(schema)]
    for key in keys:
        if key not in valid:
            what = f"valid: {', '.join(valid)}" if valid else "it takes none"
            raise OptionsError(f"method.options.{key}: {method} has no such option; {what}")


def typed_options(method: str, schema: type, values: Mapping[str, Any] | None = None) -> MethodOptions:
    """``values`` (the composed ``method.options``, or keyword arguments) as an instance of the
    dataclass ``schema``, defaults filled in; OptionsError (module docstring)."""
    values = dict(values or {})
    check_keys(method, schema, values)
    try:
        options = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), values))
    except OmegaConfBaseException as e:
        key = str(e.key)
        raise OptionsError(f"method.options.{key}={values.get(key)!r}: {str(e).splitlines()[0]}") from None
    for f in fields(schema):
        valid = f.metadata.get("choices")
        if valid and getattr(options, f.name) not in valid:
            raise OptionsError(f"method.options.{f.name}={getattr(options, f.name)!r}: valid: {', '.join(valid)}")
    try:
        check_ranges(options, "method.options.")
        options.check()
    except ValueError as e:
        raise OptionsError(f"{method}: {e}") from None
    return options
