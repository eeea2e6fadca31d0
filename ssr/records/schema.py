"""The record contract: the MCAP format constants, the JSON channels' schemas, the per-trial row
(:class:`TrialRow`) and where a sweep keeps each record (:class:`RunLayout`)."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np

STEP_NS = 1_000_000_000   # old records (no STEP_IN_SEQUENCE channel metadata): step = log_time // STEP_NS
STEP_IN_SEQUENCE = {"ssr.step": "sequence"}   # channel metadata: each message's sequence is its step
MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ssr"
NOMINAL_ENV = "sim"   # the nominal simulator's env name: its records sit directly in the seed folder


class RecordError(RuntimeError):
    """A trial record is truncated, corrupt, or lacks what was asked for."""

    @classmethod
    def corrupt(cls, path: Path, what: str) -> "RecordError":
        """The error for a file that cannot be read past some point; ``what``: the short reason,
        also kept as ``err.what`` for one-line reports."""
        err = cls(f"{path}: MCAP file is truncated or corrupt ({what}); read_trial(path, recover=True) or "
                  f"`python -m ssr.record recover {path}` gets what it holds")
        err.what = what
        return err


# ------------------------------------------------------------------------------ the trial row

_COLUMN = {"column": True}   # a column every per-trial table has (ROW_FIELDS)


@dataclass(frozen=True)
class TrialRow:
    """The per-trial row: a record's /summary message (its last), a line of ``OUT/index.jsonl``
    and a row of the tables. Fields in the order the summary holds them.

    Identity: ``method``; ``fold`` (the held-out test task) and ``task`` (the same task);
    ``env`` (``"sim"``: the nominal simulator); ``trial`` (index in the fold, 0..999); ``seed``
    (the initial scene's, the same for every method, env and policy seed); ``policy_seed`` (the
    training seed of the method's checkpoints; tables without it read 0).
    Outcome: ``success``; ``n_actions`` (actions executed); ``ideal_actions`` (a perfect trial's,
    the task's); ``max_progress`` (the highest progress reading, 1..4, the initial one included);
    ``progress_seq`` (the progress after each step); ``had_reversal`` (any drop of progress from
    one reading to the next, the initial one included); ``train_steps`` and ``annotated_actions``
    (of the method's learned checkpoints, 0 without).
    Only in a sweep's records: ``initial_progress`` (1..4); ``end_reason`` (``"success"``,
    ``"budget"``, ``"no_change"`` ...); ``redraws`` (initial scenes redrawn); ``pair_decisions``
    (decisions between policy-demo pairs) and ``tied_decisions`` (those with more than one pair
    at the minimum); ``profile``; ``wall_s`` (seconds, wall clock); ``path`` (the record's,
    relative to OUT, ``/``-separated); ``fingerprint`` (sha256 hex of the trial's inputs, None
    without one); ``config`` (sha256 hex of those inputs without the trial index and scene seed:
    one value for every trial of one config; None in records made before it existed).
    """

    method: str = field(metadata=_COLUMN)
    fold: str = field(metadata=_COLUMN)
    task: str = field(metadata=_COLUMN)
    env: str = field(metadata=_COLUMN)
    trial: int = field(metadata=_COLUMN)
    seed: int = field(metadata=_COLUMN)
    policy_seed: int
    success: bool = field(metadata=_COLUMN)
    n_actions: int = field(metadata=_COLUMN)
    ideal_actions: int = field(metadata=_COLUMN)
    max_progress: int = field(metadata=_COLUMN)
    progress_seq: list[int] = field(metadata=_COLUMN)
    had_reversal: bool = field(metadata=_COLUMN)
    train_steps: int = field(metadata=_COLUMN)
    annotated_actions: int = field(metadata=_COLUMN)
    initial_progress: int
    end_reason: str | None
    redraws: int
    tied_decisions: int
    pair_decisions: int
    profile: str
    wall_s: float
    path: str
    fingerprint: str | None
    config: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """{field: value} in field order, the values as given (not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


ROW_FIELDS = tuple(f.name for f in fields(TrialRow) if f.metadata.get("column"))

_INT_OR_NULL = {"type": ["integer", "null"]}
_PX = {"type": ["array", "null"], "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}
JSON_SCHEMAS: dict[str, dict] = {
    "/step": {
        "title": "ssr.Step", "type": "object", "required": ["step"],
        "properties": {"step": {"type": "integer", "minimum": 0}, "action": {"type": ["object", "null"]},
                       "primitive": {"type": ["string", "null"]}, "progress_before": _INT_OR_NULL,
                       "progress_after": _INT_OR_NULL, "reversal": {"type": ["boolean", "null"]},
                       "timings": {"type": ["object", "null"]}},
    },
    "/decision": {
        "title": "ssr.Decision", "type": "object", "required": ["step"],
        "properties": {
            "step": {"type": "integer", "minimum": 0}, "chosen": _INT_OR_NULL,
            "pairs": {"type": "array", "items": {
                "type": "object", "required": ["policy", "demo", "a_d_px", "a_l_px"],
                "properties": {"policy": {"type": "string"}, "demo": {"type": "integer"}, "a_d_px": _PX,
                               "a_l_px": _PX, "a_rematch_px": _PX, "l2cd": {"type": ["number", "null"]},
                               "ccd": {"type": ["number", "null"]}, "demo_color_topic": {"type": "string"}}}},
            "points": {"type": "array", "items": {
                "type": "object", "required": ["px"],
                "properties": {"px": _PX, "label": {"type": ["string", "null"]},
                               "score": {"type": ["number", "null"]}}}},
        },
    },
    "/summary": {
        "title": "ssr.Summary", "type": "object", "required": list(ROW_FIELDS),
        "properties": {"success": {"type": "boolean"}, "n_actions": {"type": "integer"},
                       "max_progress": {"type": "integer"}, "progress_seq": {"type": "array"},
                       "had_reversal": {"type": "boolean"}, "end_reason": {"type": ["string", "null"]},
                       "policy_seed": {"type": "integer", "minimum": 0},
                       "fingerprint": {"type": ["string", "null"]}, "config": {"type": ["string", "null"]}},
    },
}


# ------------------------------------------------------------------------------- JSON values


def to_jsonable(obj: Any, where: str = "$") -> Any:
    """Plain JSON value for ``obj``: numpy arrays -> lists, numpy scalars -> Python, NaN/inf -> None,
    tuples -> lists, objects with ``to_dict()`` and dataclasses -> dicts, paths -> str.

    Raises TypeError naming the JSON path (``where``) of a value that cannot be recorded."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), where)
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, int, np.integer)):
                raise TypeError(f"{where}: dict key {k!r} ({type(k).__name__}) is not a str or int")
            out[str(k)] = to_jsonable(v, f"{where}.{k}")
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if hasattr(obj, "to_dict"):
        return to_jsonable(obj.to_dict(), where)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj), where)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{where}: cannot record a {type(obj).__name__} as JSON")


def json_bytes(obj: Any) -> bytes:
    """``obj`` as compact JSON (:func:`to_jsonable` first): a JSON channel's message."""
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":")).encode()


# ------------------------------------------------------------------------------ the run layout

_RECORD_NAME = re.compile(r"trial_(\d+)\.mcap")
_SEED_DIR = re.compile(r"s(\d+)")


def _hidden(rel: Path) -> bool:
    """Whether a folder of ``rel`` (relative to OUT) is hidden: ``.damaged/``, ``.hydra/`` ..."""
    return any(p.startswith(".") for p in rel.parts[:-1])


@dataclass(frozen=True)
class RunLayout:
    """Where a sweep keeps one trial's record, relative to its folder OUT::

        <method>/<fold>/s<policy_seed>/trial_NNN.mcap          nominal sim (env "sim")
        <method>/<fold>/s<policy_seed>/<env>/trial_NNN.mcap    any other env

    so a shifted run never overwrites a nominal one and seeds never mix. NNN: the trial index,
    at least 3 digits. Only ``trial_<digits>.mcap`` files outside hidden folders count as records
    (:meth:`is_record`), so ``*.recovered.mcap``, ``*.tmp``, ``*.claim``, ``.damaged/`` and
    ``.hydra/`` never reach the tables.
    """

    method: str
    fold: str
    policy_seed: int
    env: str = NOMINAL_ENV
    trial: int = 0   # 0 where only the folder is wanted

    @property
    def folder(self) -> Path:
        """``<method>/<fold>/s<policy_seed>[/<env>]``: the folder of the run's records."""
        base = Path(self.method) / self.fold / f"s{int(self.policy_seed)}"
        return base if self.env == NOMINAL_ENV else base / self.env

    @property
    def rel(self) -> Path:
        """The record's path relative to OUT."""
        return self.folder / f"trial_{int(self.trial):03d}.mcap"

    def path(self, out: str | os.PathLike) -> Path:
        """The record's path in the sweep folder ``out``."""
        return Path(out) / self.rel

    @classmethod
    def parse(cls, rel: str | os.PathLike) -> "RunLayout":
        """The layout of a record path relative to OUT (the inverse of :attr:`rel`); ValueError
        for any other path."""
        parts, trial = Path(rel).parts, RunLayout.trial_of(rel)
        seed = _SEED_DIR.fullmatch(parts[2]) if len(parts) in (4, 5) else None
        env = parts[3] if len(parts) == 5 else NOMINAL_ENV
        if seed is None or trial is None or (len(parts) == 5 and env == NOMINAL_ENV) or _hidden(Path(rel)):
            raise ValueError(f"{rel} is not a record path <method>/<fold>/s<policy_seed>/[<env>/]trial_NNN.mcap")
        return cls(parts[0], parts[1], int(seed.group(1)), env, trial)

    @staticmethod
    def is_record(path: Path, out: Path) -> bool:
        """A trial record of the sweep folder ``out``: ``trial_<digits>.mcap``, no hidden folder
        between (ValueError when ``path`` is not under ``out``)."""
        rel = path.relative_to(out)
        return RunLayout.trial_of(rel) is not None and not _hidden(rel)

    @staticmethod
    def find(out: str | os.PathLike) -> list[Path]:
        """Every record in ``out`` (sorted), per :meth:`is_record`; symlinks and other non-folders
        included (a sweep quarantines them)."""
        out = Path(out)
        return sorted(p for p in out.rglob("trial_*.mcap") if RunLayout.is_record(p, out) and not p.is_dir())

    @staticmethod
    def trial_of(path: str | os.PathLike) -> int | None:
        """The trial index a record's file name holds (``trial_<digits>.mcap``), None for any other name."""
        m = _RECORD_NAME.fullmatch(Path(path).name)
        return int(m.group(1)) if m else None

    @staticmethod
    def seed_of(path: str | os.PathLike) -> int | None:
        """The policy seed a record's folders name: the innermost ``s<k>`` folder, None without
        one (records made before policy seeds)."""
        for part in reversed(Path(path).parent.parts):
            m = _SEED_DIR.fullmatch(part)
            if m:
                return int(m.group(1))
        return None


INDEX = "index.jsonl"   # OUT/index.jsonl: a sweep's summary rows, one JSON object a line (a cache of the records)


def read_index(path: str | os.PathLike, require: tuple[str, ...] = ()) -> tuple[list[dict], list[str]]:
    """The rows of an ``index.jsonl`` and, for each line that is not a row, ``"<path>:<n>: why"``.

    A row is a JSON object holding every key of ``require``; blank lines are skipped. The reader
    keeps going past bad lines: each caller picks its rule (a sweep rebuilds the index from the
    records, the tables warn and count, a commit refuses). FileNotFoundError when there is none.
    """
    rows, bad = [], []
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError as e:
            bad.append(f"{path}:{n}: not a JSON line ({getattr(e, 'msg', e)})")
            continue
        if not isinstance(row, dict):
            bad.append(f"{path}:{n}: a JSON {type(row).__name__}, not a trial row")
            continue
        missing = [k for k in require if k not in row]
        if missing:
            bad.append(f"{path}:{n}: a trial row without {missing}")
            continue
        rows.append(row)
    return rows, bad
