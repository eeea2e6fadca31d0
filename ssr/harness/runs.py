"""A sweep folder (``out=``): the trial records are the truth, ``OUT/index.jsonl`` a cache.

Layout::

    OUT/<method>/<fold>/s<policy_seed>/[<env>/]trial_NNN.mcap   the records (ssr.records.RunLayout)
    OUT/index.jsonl        one JSON row per record: its summary (``path`` relative to OUT)
    OUT/.damaged/          records that failed validation, moved aside (never read by the tables)
    OUT/.lock              the folder lock (ssr.harness.claims); ``*.mcap.claim``: per-trial claims
    OUT/.hydra/            Hydra's per-sweep logs and configs

Only ``trial_<digits>.mcap`` outside hidden folders counts as a record (:func:`record_files`),
so ``*.recovered.mcap``, ``*.tmp``, ``*.claim`` and ``.damaged/`` never reach the tables.

:func:`inspect` classifies one record against the fingerprint a trial should have:
``missing``, ``done`` (valid summary, same fingerprint), ``changed`` (valid, other fingerprint)
or ``damaged`` (empty, truncated, corrupt, a symlink, or a summary that is not this trial's).
Every index write holds the folder lock; :func:`upsert_row` replaces a path's row instead of
adding a second one, and :func:`sync_index` rewrites the whole index from the records whenever
it disagrees with them (a row missing, extra, duplicated, unreadable, or different).
"""
from __future__ import annotations

import json
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from ssr.harness.claims import folder_lock
from ssr.records import INDEX, RecordError, RunLayout, read_index, read_trial_summary, to_jsonable, validate_trial

DAMAGED = ".damaged"
record_files = RunLayout.find   # every record in OUT (sorted), per RunLayout.is_record


@dataclass
class RecordState:
    """kind: missing | done | changed | damaged; summary: the record's row when readable;
    detail: why a record is damaged."""

    kind: str
    summary: dict | None = None
    detail: str = ""


def inspect(path: Path, expect: Mapping[str, object], fingerprint: str) -> RecordState:
    """Classify the record at ``path``; ``expect`` holds the identity fields its summary must have
    (method, fold, env, trial, policy_seed)."""
    if not os.path.lexists(path):
        return RecordState("missing")
    if path.is_symlink():
        return RecordState("damaged", detail="a symlink")
    if path.stat().st_size == 0:
        return RecordState("damaged", detail="empty")
    try:
        summary = validate_trial(path)
    except (RecordError, OSError) as e:
        return RecordState("damaged", detail=getattr(e, "what", None) or str(e).split(": ", 1)[-1].split(";")[0])
    wrong = [k for k, v in expect.items() if summary.get(k, 0 if k == "policy_seed" else None) != v]
    if wrong:
        got = ", ".join(f"{k}={summary.get(k)!r}" for k in wrong)
        return RecordState("damaged", summary, f"its summary is another trial's ({got})")
    if summary.get("fingerprint") != fingerprint:
        return RecordState("changed", summary)
    return RecordState("done", summary)


def quarantine(out: Path, path: Path, reason: str) -> Path:
    """Move a damaged record to ``OUT/.damaged/<relative path>.<UTC time>-<pid>``; returns it."""
    refuse_symlink(out / DAMAGED)
    rel = path.relative_to(out)
    dest = out / DAMAGED / rel.parent / f"{rel.name}.{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{os.getpid()}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.replace(path, dest)
    with open(dest.with_name(dest.name + ".why"), "w", encoding="utf-8") as f:
        f.write(reason + "\n")
    return dest


# ----------------------------------------------------------------------------------- the index


def row_of(summary: Mapping, rel: str) -> dict:
    """The index row of a record: its summary as the record holds it (plain JSON values), with
    ``path`` its place relative to OUT."""
    return {**to_jsonable(summary), "path": rel}


def _line(row: Mapping) -> str:
    return json.dumps(row, sort_keys=True, default=str)


def _read_index(out: Path) -> tuple[list[dict], int]:
    """(rows, unreadable line count); no index -> ([], 0)."""
    try:
        rows, bad = read_index(out / INDEX, require=("path",))
    except FileNotFoundError:
        return [], 0
    kept = [r for r in rows if isinstance(r["path"], str)]
    return kept, len(bad) + len(rows) - len(kept)


def refuse_symlink(path: Path) -> None:
    """JobFailed (one line) when ``path`` (OUT's index, lock or quarantine folder) is a symlink:
    writing through it would put files outside OUT."""
    from ssr.harness.sweeper import JobFailed

    if path.is_symlink():
        raise JobFailed(f"{path} is a symlink (to {os.readlink(path)}); refusing to follow it out of "
                        f"{path.parent}: remove it and resume")


def _clean_temporaries(out: Path) -> None:
    """Remove ``.index.jsonl.<pid>.<token>.tmp`` files of writers that are gone (killed mid-rewrite);
    called under the folder lock."""
    for tmp in out.glob(f".{INDEX}.*.tmp"):
        pid = tmp.name.split(".")[3] if len(tmp.name.split(".")) > 4 else ""
        if not pid.isdigit() or not Path(f"/proc/{pid}").exists():
            tmp.unlink(missing_ok=True)


def _write_index(out: Path, rows: Iterable[Mapping]) -> None:
    """Replace the index atomically: a temporary name unique to this writer, created exclusively
    (never through a symlink), written, fsynced, renamed over the index."""
    _clean_temporaries(out)
    tmp = out / f".{INDEX}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.writelines(_line(r) + "\n" for r in rows)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out / INDEX)


def upsert_row(out: Path, row: Mapping) -> None:
    """Put one record's row into the index: appended, or replacing that path's old row."""
    refuse_symlink(out / INDEX)
    with folder_lock(out):
        rows, bad = _read_index(out)
        if bad or any(r["path"] == row["path"] for r in rows):
            _write_index(out, [r for r in rows if r["path"] != row["path"]] + [dict(row)])
        else:
            with open(out / INDEX, "a", encoding="utf-8") as f:
                f.write(_line(row) + "\n")


def sync_index(out: Path, known: Mapping[str, Mapping] | None = None) -> str | None:
    """Rewrite the index from the records when it disagrees with them; returns why, or None.

    ``known``: {relative path: summary} already read from records; a row that differs from its
    record's summary also makes the index stale. Damaged records are left out (the sweep that
    owns them moves them aside and redoes them)."""
    refuse_symlink(out / INDEX)
    with folder_lock(out):
        rows, bad = _read_index(out)
        files = {p.relative_to(out).as_posix(): p for p in record_files(out)}
        paths = [r["path"] for r in rows]
        why = None
        if bad:
            why = f"{bad} unreadable line(s)"
        elif len(paths) != len(set(paths)):
            why = "rows for the same record twice"
        elif set(paths) != set(files):
            missing, extra = len(set(files) - set(paths)), len(set(paths) - set(files))
            why = f"{missing} record(s) without a row, {extra} row(s) without a record"
        else:
            by_path = {r["path"]: r for r in rows}
            if any(_line(by_path[p]) != _line(row_of(s, p)) for p, s in (known or {}).items() if p in by_path):
                why = "rows that differ from their records"
        if why is None:
            return None
        fresh = []
        for rel, path in sorted(files.items()):
            try:
                fresh.append(row_of(known[rel] if known and rel in known else read_trial_summary(path), rel))
            except (RecordError, OSError):
                continue
        _write_index(out, fresh)
        return why
