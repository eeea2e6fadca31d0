"""The command-line idiom of the apps that are not Hydra multiruns (``ssr.demos``, ``ssr.bench``):
positional words plus ``key=value`` options typed by a dataclass.

    @dataclass
    class WorldBench:
        profile: str = "cpu"
        trials: int = 50

    words, opts = key_values(["world", "trials=3"], WorldBench)   # ["world"], WorldBench("cpu", 3)

An unknown key or a value of the wrong type is a :class:`UsageError` in one line naming the valid
keys or the expected type. (The sweeping apps use Hydra with typed structured configs instead.)
"""
from __future__ import annotations

import typing
from dataclasses import fields
from typing import Any, Sequence, TypeVar

T = TypeVar("T")
_TRUE, _FALSE = {"1", "true", "yes", "on"}, {"0", "false", "no", "off"}


class UsageError(ValueError):
    """A bad command line: the message is one line, ready to print after ``error: ``."""


def _convert(key: str, text: str, kind: Any) -> Any:
    args = typing.get_args(kind)
    if type(None) in args:   # Optional[X]
        if text.lower() in ("null", "none"):
            return None
        kind = next(a for a in args if a is not type(None))
    if kind is bool:
        if text.lower() in _TRUE | _FALSE:
            return text.lower() in _TRUE
        raise UsageError(f"{key}={text!r}: use true or false")
    if kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            raise UsageError(f"{key}={text!r} is not {'an integer' if kind is int else 'a number'}") from None
    return text


def key_values(args: Sequence[str], schema: type[T]) -> tuple[list[str], T]:
    """``args`` -> (the words without ``=``, an instance of the dataclass ``schema`` with the given
    options converted to its field types and the rest at their defaults)."""
    words, given = [], {}
    for arg in args:
        key, eq, value = arg.partition("=")
        if eq:
            given[key] = value
        else:
            words.append(arg)
    names = [f.name for f in fields(schema)]
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise UsageError(f"unknown option(s) {unknown}; valid: {', '.join(n + '=' for n in names)}")
    hints = typing.get_type_hints(schema)
    return words, schema(**{k: _convert(k, v, hints[k]) for k, v in given.items()})


def at_least(key: str, value: int | None, lo: int) -> None:
    """UsageError unless ``value`` (when given) is at least ``lo``."""
    if value is not None and value < lo:
        raise UsageError(f"{key}={value}: must be >= {lo}")
