"""Load and validate per-trial rows (``ssr.records.TrialRow``: the per-trial record).

Sources: a sweep's ``RUNS_DIR`` (its ``index.jsonl`` when fresh, else the ``trial_*.mcap``
records through ``ssr.records.read_trial_summary``) and external CSV/parquet tables with the
same columns (e.g. a real robot's log).

The folder is verified, not trusted: a fresh index's rows are checked against the summaries of
the records beside them (about 3 ms a record) and a row that disagrees is replaced by its record's,
with a warning; an index alone (``results/cpu``: no records) is read as it is. A record whose
summary names another method, fold, seed, env or trial than its place is skipped with a warning,
a row is always where its record really is (never the path its summary claims), no index path
may leave the folder, and cells whose trials carry two ``config`` hashes are flagged. A sweep's records lie at
``OUT/<method>/<fold>/s<k>/[<env>/]trial_NNN.mcap`` (policy seed k; ``ssr.records.RunLayout``);
records made before policy seeds lie at ``OUT/<method>/<fold>[/<env>]/trial_NNN.mcap`` and read as
seed 0. Folders whose name starts with a dot (``.damaged/``) and files not named exactly
``trial_<n>.mcap`` (``*.recovered.mcap``) are never read. Problems are never silent: bad columns or values raise
:class:`TrialDataError` naming them; skipped files are counted in one :class:`AnalysisWarning`.

``policy_seed`` (the training seed of the method's checkpoints, part of the trial key) may be
missing: it is 0 then, as for every record made before policy seeds.

Only ``trial_<digits>.mcap`` files outside hidden folders are records (the rule of
``ssr.records.RunLayout.is_record``): ``*.recovered.mcap``, ``.damaged/`` and ``.hydra/`` are never read.

``had_reversal`` may be missing (column or value): it is derived from ``progress_seq``. When
both are present and disagree, ``progress_seq`` (the evidence) wins and a warning counts the
rows, because the metric definition is "any drop of progress from one action to the next".

Optional columns with defaults: ``policy_seed`` (the training run of the method's learned
policies: 0 when absent, as before seeds existed) and ``profile`` ("unknown" when absent). A trial
is keyed by (method, fold, task, env, profile, policy_seed, trial).

Progress scoring: validated rows score ``max_progress`` by a rule (``topple_scoring``;
``analysis.metrics.scored_max_progress``): "original" (default, the original's test statistics)
or "project" (the earlier rule: a topple keeps the progress before the toppling action). The
recorded value is kept in ``max_progress_raw`` and the rule in ``topple_scoring``, so validating
validated rows again gives the same values (docs/original_protocol.md).

Scene sets (:data:`SCENE_SETS`): named ranges of trial indices ("test": 0-49, the committed
scenes; "replication": 50-99); other indices are the set "other". tables.py shows each set present
and the sets pooled when the rows hold more than one.

This module sits above ``analysis.metrics`` (pure functions, imported here) and below
``analysis.summary`` and ``analysis.tables``.
"""
from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from analysis.metrics import MAX_PROGRESS, PROGRESS_SCORING, detect_reversal, parse_progress_seq, scored_max_progress
from ssr.records import INDEX, ROW_FIELDS, RunLayout, read_index

DEFAULT_SCORING = "original"    # analysis.metrics.PROGRESS_SCORING; tables.py --topple-scoring
RAW_MAX, SCORING_COL = "max_progress_raw", "topple_scoring"
COLUMNS = ROW_FIELDS   # the per-trial row's required columns (ssr.records.TrialRow)
OPTIONAL_COLUMNS = ("had_reversal", "policy_seed", "profile")
KEY = ("method", "fold", "task", "env", "profile", "policy_seed", "trial")
UNKNOWN_PROFILE = "unknown"
_TRUE, _FALSE = {"true", "1", "yes", "t", "y"}, {"false", "0", "no", "f", "n"}


class TrialDataError(ValueError):
    """Per-trial rows that cannot be used (missing columns, bad values, duplicates)."""


class AnalysisWarning(UserWarning):
    """Something was skipped or corrected while loading trials."""


def warn(message: str) -> None:
    """Emit ``message`` as an AnalysisWarning and on stderr (never silently)."""
    warnings.warn(message, AnalysisWarning, stacklevel=2)
    print(f"warning: {message}", file=sys.stderr)


# --- validation ------------------------------------------------------------------------------
def _fail(source: str, col: str, bad: pd.Series, expected: str) -> None:
    shown = ", ".join(f"row {i}: {v!r}" for i, v in list(bad.items())[:5])
    more = f" (and {len(bad) - 5} more)" if len(bad) > 5 else ""
    raise TrialDataError(f"{source}: column {col!r} has {len(bad)} bad value(s): {shown}{more}; "
                         f"expected {expected}")


def _missing(v: object) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or v is pd.NA


def _as_bool(s: pd.Series, col: str, source: str, allow_missing: bool = False) -> pd.Series:
    def conv(v: object) -> object:
        if _missing(v):
            return None
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        if isinstance(v, (int, float, np.integer, np.floating)) and v in (0, 1):
            return bool(v)
        if isinstance(v, str) and v.strip().lower() in _TRUE | _FALSE:
            return v.strip().lower() in _TRUE
        return "bad"
    out = s.map(conv).astype(object)
    bad = out.map(lambda v: v == "bad" or (v is None and not allow_missing))
    if bad.any():
        _fail(source, col, s[bad], "booleans (true/false or 1/0)")
    return out


def _as_int(s: pd.Series, col: str, source: str, lo: int | None = None,
            hi: int | None = None) -> pd.Series:
    num = pd.to_numeric(s, errors="coerce")
    if pd.api.types.is_integer_dtype(num) and not pd.api.types.is_bool_dtype(num):
        ok = pd.Series(True, index=s.index)  # exact: large seeds must not pass through float
    else:
        num = num.astype(float)
        # finite and exact in a float (|v| <= 2**53): inf or 1e30 would not survive the cast to int64
        ok = num.notna() & np.isfinite(num) & (num == np.floor(num)) & (num.abs() <= 2.0 ** 53)
    if lo is not None:
        ok &= num >= lo
    if hi is not None:
        ok &= num <= hi
    if not ok.all():
        rng = f" in {lo}..{hi}" if hi is not None else (f" >= {lo}" if lo is not None else "")
        _fail(source, col, s[~ok], f"integers{rng}")
    return num.astype(np.int64)


def _as_str(s: pd.Series, col: str, source: str) -> pd.Series:
    bad = s.map(lambda v: _missing(v) or str(v).strip() == "")
    if bad.any():
        _fail(source, col, s[bad], "non-empty text")
    return s.map(lambda v: str(int(v)) if isinstance(v, float) and v.is_integer() else str(v)
                 ).astype(str)


def _as_seq(s: pd.Series, source: str) -> pd.Series:
    def conv(v: object) -> object:
        try:
            return parse_progress_seq(v)
        except ValueError as e:
            return e
    out = s.map(conv).astype(object)
    bad = out.map(lambda v: isinstance(v, ValueError) or any(not 1 <= p <= MAX_PROGRESS for p in v))
    if bad.any():
        _fail(source, "progress_seq", s[bad], f"progress values 1..{MAX_PROGRESS} per action, "
              "as a list or a space-separated string")
    return out


def validate_trials(df: pd.DataFrame, source: str = "trials",
                    topple_scoring: str | None = None) -> pd.DataFrame:
    """Check and normalise per-trial rows; returns a new frame (extra columns are kept).

    Raises TrialDataError naming missing columns, bad values, rows whose progress_seq length
    differs from n_actions or exceeds max_progress, successes without max_progress 4, and
    duplicate trials (same KEY). Adds ``policy_seed`` (0) and ``profile`` ("unknown") when absent
    and fills their missing values the same way. ``max_progress`` becomes the scored progress
    (module docstring): ``topple_scoring`` names the rule; None keeps the rule a validated row
    carries (its ``topple_scoring`` column), else :data:`DEFAULT_SCORING`.
    """
    if topple_scoring is not None and topple_scoring not in PROGRESS_SCORING:
        raise TrialDataError(f"topple scoring {topple_scoring!r}: valid: {', '.join(PROGRESS_SCORING)}")
    if not isinstance(df, pd.DataFrame):
        raise TrialDataError(f"{source}: expected a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in COLUMNS if c not in df.columns and c not in OPTIONAL_COLUMNS]
    if missing:
        raise TrialDataError(f"{source}: missing column(s) {missing}; a per-trial row needs "
                             f"{', '.join(COLUMNS)} (had_reversal optional)")
    if df.empty:
        raise TrialDataError(f"{source}: no trial rows")
    out = df.reset_index(drop=True).copy()
    out["policy_seed"] = out["policy_seed"].map(lambda v: 0 if _missing(v) else v) \
        if "policy_seed" in out.columns else 0
    out["profile"] = out["profile"].map(lambda v: UNKNOWN_PROFILE if _missing(v) or str(v).strip()
                                        == "" else v) if "profile" in out.columns else UNKNOWN_PROFILE
    for c in ("method", "fold", "task", "env", "profile"):
        out[c] = _as_str(out[c], c, source)
    out["policy_seed"] = _as_int(out["policy_seed"], "policy_seed", source, lo=0)
    out["trial"] = _as_int(out["trial"], "trial", source, lo=0)
    seeds = out["policy_seed"] if "policy_seed" in out.columns else pd.Series(0, index=out.index)
    out["policy_seed"] = _as_int(seeds.map(lambda v: 0 if _missing(v) else v), "policy_seed", source, lo=0)
    out["seed"] = _as_int(out["seed"], "seed", source)
    out["n_actions"] = _as_int(out["n_actions"], "n_actions", source, lo=0)
    out["ideal_actions"] = _as_int(out["ideal_actions"], "ideal_actions", source, lo=1)
    if RAW_MAX in out.columns:  # validated before: max_progress is a score, the record's value is here
        out[RAW_MAX] = out[RAW_MAX].where(out[RAW_MAX].map(lambda v: not _missing(v)), out["max_progress"])
    else:
        out[RAW_MAX] = out["max_progress"]
    out[RAW_MAX] = _as_int(out[RAW_MAX], "max_progress", source, 1, MAX_PROGRESS)
    out["train_steps"] = _as_int(out["train_steps"], "train_steps", source, lo=0)
    out["annotated_actions"] = _as_int(out["annotated_actions"], "annotated_actions", source, lo=0)
    out["success"] = _as_bool(out["success"], "success", source).astype(bool)
    out["progress_seq"] = _as_seq(out["progress_seq"], source)

    lengths = out["progress_seq"].map(len)
    if (lengths != out["n_actions"]).any():
        bad = lengths != out["n_actions"]
        shown = out.loc[bad].apply(lambda r: f"{list(r['progress_seq'])} with n_actions="
                                   f"{r['n_actions']}", axis=1)
        _fail(source, "progress_seq", shown, "one progress value per action (length == n_actions)")
    topple = _topples(out)
    raw = out[RAW_MAX]
    counted = [v[:-1] if t else v for v, t in zip(out["progress_seq"], topple)]
    seq_max = pd.Series([max(v, default=1) for v in counted], index=out.index)
    if (seq_max > raw).any():
        _fail(source, "max_progress", raw[seq_max > raw], "max_progress >= every value in progress_seq")
    if (out["success"] & (raw < MAX_PROGRESS)).any():
        _fail(source, "max_progress", raw[out["success"] & (raw < 4)], "4 on every successful trial")
    _fix_reversals(out, source)
    _score_progress(out, topple, topple_scoring, source)
    dup = out.duplicated(list(KEY), keep=False)
    if dup.any():
        keys = out.loc[dup, list(KEY)].drop_duplicates().head(5).to_dict("records")
        raise TrialDataError(f"{source}: {int(dup.sum())} rows share a trial key {KEY}, e.g. "
                             f"{keys}; pass each sweep's results only once, and give each "
                             "training run its own policy_seed")
    return out


TOPPLE = "topple"


def _topples(out: pd.DataFrame) -> pd.Series:
    """(rows,) bool: the trial ended in a topple (False where no end_reason is recorded)."""
    if "end_reason" not in out.columns:
        return pd.Series(False, index=out.index)
    return out["end_reason"].astype(str) == TOPPLE


def _initial(out: pd.DataFrame) -> pd.Series:
    """(rows,) the progress before the first action, or None where the row does not say."""
    if "initial_progress" not in out.columns:
        return pd.Series([None] * len(out), index=out.index, dtype=object)
    start = pd.to_numeric(out["initial_progress"], errors="coerce")
    return start.map(lambda v: None if pd.isna(v) else int(v)).astype(object)


def _score_progress(out: pd.DataFrame, topple: pd.Series, rule: str | None, source: str) -> None:
    """Set max_progress to each row's scored progress (``analysis.metrics.scored_max_progress``)
    from its record value (``max_progress_raw``), its progress_seq and success.

    A toppled tower reads as "unstacked" (progress 4), so the raw maximum would credit the topple
    itself. "original" (default) is the original's test statistics: the maximum reading after
    each action, for unstack an immediate end scoring 1 and a failed trial that read 4 scoring its
    second-to-last reading (which also covers an unstack trial ended by a block leaving the
    workspace); "project" leaves the toppling action's reading out of a topple's maximum (the
    initial progress counts). A trial that ends with a block outside the workspace is otherwise
    credited as read, under both rules (docs/original_protocol.md). Records keep the raw value;
    only the tables use this one. Idempotent: validating validated rows again gives the same
    values. ``rule``: None keeps each row's ``topple_scoring`` (else :data:`DEFAULT_SCORING`).
    """
    if rule is not None:
        rules = pd.Series(rule, index=out.index)
    elif SCORING_COL in out.columns:
        rules = out[SCORING_COL].map(lambda v: DEFAULT_SCORING if _missing(v) or str(v).strip() == ""
                                     else str(v).strip())
        bad = ~rules.isin(PROGRESS_SCORING)
        if bad.any():
            _fail(source, SCORING_COL, out.loc[bad, SCORING_COL], " or ".join(PROGRESS_SCORING))
    else:
        rules = pd.Series(DEFAULT_SCORING, index=out.index)
    start = _initial(out)
    out["max_progress"] = [scored_max_progress(rules[i], out.at[i, "task"], out.at[i, "progress_seq"],
                                               bool(out.at[i, "success"]), int(out.at[i, RAW_MAX]),
                                               start[i], bool(topple[i])) for i in out.index]
    out["max_progress"] = out["max_progress"].astype(np.int64)
    out[SCORING_COL] = rules


def _fix_reversals(out: pd.DataFrame, source: str) -> None:
    """had_reversal from progress_seq: any drop from one reading to the next, the initial progress
    (when the row has it) included, as ``ssr.harness.trial.had_reversal`` records it: a trial may start
    above progress 1, and a first action that undoes that progress is a reversal."""
    start = _initial(out)
    derived = pd.Series([detect_reversal(seq, initial=start[i]) for i, seq in out["progress_seq"].items()],
                        index=out.index, dtype=bool)
    if "had_reversal" not in out.columns:
        out["had_reversal"] = derived
        return
    given = _as_bool(out["had_reversal"], "had_reversal", source, allow_missing=True)
    disagree = given.map(lambda v: v is not None) & (given != derived)
    if disagree.any():
        eg = out.loc[disagree, list(KEY)].head(3).to_dict("records")
        warn(f"{source}: had_reversal disagrees with progress_seq in {int(disagree.sum())} "
             f"row(s) (e.g. {eg}); using the value recomputed from progress_seq")
    out["had_reversal"] = derived


# --- external tables -------------------------------------------------------------------------
def read_trials_file(path: Path | str, topple_scoring: str | None = None) -> pd.DataFrame:
    """Read and validate a CSV or parquet table of per-trial rows (``topple_scoring``: as
    :func:`validate_trials`)."""
    p = Path(path)
    if not p.is_file():
        raise TrialDataError(f"--trials {p}: no such file")
    suffix = p.suffix.lower()
    if suffix not in (".csv", ".parquet", ".pq"):
        raise TrialDataError(f"--trials {p}: unsupported format {suffix!r}; use .csv or .parquet")
    try:
        if suffix == ".csv":
            df = pd.read_csv(p, dtype={"progress_seq": str}, encoding="utf-8")
        else:
            df = pd.read_parquet(p)
    except (UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError, OSError,
            ValueError) as e:
        kind = "a UTF-8 text CSV" if suffix == ".csv" else "a parquet file"
        detail = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise TrialDataError(f"--trials {p}: not readable as {kind} ({detail}); pass a per-trial "
                             "table written by pandas' to_csv or to_parquet") from None
    df["source"] = str(p)
    return validate_trials(df, source=str(p), topple_scoring=topple_scoring)


# --- sweep directories -----------------------------------------------------------------------
def trial_files(root: Path) -> list[Path]:
    """Every record under root (``ssr.records.RunLayout.find``), regular files only, sorted."""
    return [p for p in RunLayout.find(root) if p.is_file()]


def seed_of_path(rel: Path | str) -> int:
    """The policy seed of a record from its folders (``RunLayout.seed_of``), else 0."""
    return RunLayout.seed_of(rel) or 0


def _index_keys(root: Path, rows: list[dict]
                ) -> tuple[set[str], dict[int, set[tuple[str, str, int]]]]:
    """Paths (relative to root) of rows that have one; trial -> {(method, fold, policy_seed)}
    for the rows without."""
    paths, by_trial = set(), {}
    for r in rows:
        if r.get("path") is not None:
            p = Path(str(r["path"]))
            if p.is_absolute() and p.resolve().is_relative_to(root.resolve()):
                p = p.resolve().relative_to(root.resolve())
            paths.add(p.as_posix())
        elif str(r.get("trial")).isdigit():
            seed = r.get("policy_seed")
            seed = int(seed) if str(seed).isdigit() else 0
            by_trial.setdefault(int(r["trial"]), set()).add(
                (str(r.get("method")), str(r.get("fold")), seed))
    return paths, by_trial


def index_is_fresh(root: Path, rows: list[dict], trial_files: Sequence[Path]) -> bool:
    """The index is stale when a trial file is missing from it or newer than it.

    When there are records to rebuild from, an index with two rows naming one path is stale too,
    and so is one with a row whose record is gone (deleted to be redone, or moved to
    ``.damaged/``). An index with no records beside it (e.g. ``results/cpu``) is read as it is.
    A file matches a row by the row's "path" (relative to root, or absolute); a row without one
    matches by (method, fold, policy_seed, trial): the trial number in ``trial_<n>.mcap``, the
    method and fold each naming a directory on the file's relative path, and the seed from an
    ``s<k>`` directory (0 without one).
    """
    mtime = (root / INDEX).stat().st_mtime
    paths, by_trial = _index_keys(root, rows)
    if trial_files and len(paths) < sum(r.get("path") is not None for r in rows):
        return False  # two rows for one record (e.g. a redone trial appended again)
    matched: set[tuple[str, str, int, int]] = set()  # (method, fold, seed, trial) of path-less rows
    for f in trial_files:
        rel = f.relative_to(root).as_posix()
        if f.stat().st_mtime > mtime:
            return False
        if rel in paths:
            continue
        t, parts = RunLayout.trial_of(f), set(Path(rel).parts[:-1])
        keys = by_trial.get(t, set()) if t is not None else set()
        seed = seed_of_path(rel)
        hits = {(meth, fold, s, t) for meth, fold, s in keys if meth in parts and fold in parts and s == seed}
        if not hits:
            return False
        matched |= hits
    if trial_files:  # a row whose record is gone
        rels = {f.relative_to(root).as_posix() for f in trial_files}
        if paths - rels:
            return False
        if any((meth, fold, s, t) not in matched for t, keys in by_trial.items()
               for meth, fold, s in keys):
            return False
    return True


def load_runs_dir(root: Path | str) -> list[dict]:
    """Trial rows of one sweep directory (index.jsonl if fresh, else the MCAP records).

    Corrupt or truncated records, ``*.mcap.tmp`` files and unreadable index lines are skipped
    and counted in one warning.
    """
    root = Path(root)
    if not root.is_dir():
        return []
    files = trial_files(root)
    tmps = sorted(p for p in root.rglob("*.mcap.tmp")
                  if not any(part.startswith(".") for part in p.relative_to(root).parts[:-1]))
    index = root / INDEX
    rows, bad_lines, corrupt = [], 0, []
    if index.is_file():
        rows, bad = read_index(index)
        bad_lines = len(bad)
    inside = [_inside(root, r.get("path")) for r in rows]
    escaping = [r for r, ok in zip(rows, inside) if not ok]
    rows = [r for r, ok in zip(rows, inside) if ok]
    differ: list[str] = []
    if not index.is_file() or not index_is_fresh(root, rows, files):
        if index.is_file():
            print(f"note: {index} is stale (trial files missing from it or newer); "
                  f"rebuilding from {len(files)} MCAP records", file=sys.stderr)
        rows, corrupt = _read_records(root, files)
    elif files:
        rows, differ = _verified(root, rows, files)
    if differ:
        warn(f"{index}: {len(differ)} row(s) disagree with their records, which were used instead "
             f"(e.g. {differ[0]}); rebuild it with `python -m ssr.sweep ...` on that out=, or delete it")
    checked = [(r, misplaced(r)) for r in rows]
    wrong = [(r, why) for r, why in checked if why]
    if wrong:
        warn(f"{root}: skipped {len(wrong)} record(s) whose summary does not match their place "
             f"(e.g. {wrong[0][0].get('path')}: {wrong[0][1]}); a record copied or moved by hand?")
        rows = [r for r, why in checked if not why]
    skipped = []
    if escaping:
        skipped.append(f"{len(escaping)} index row(s) whose path leaves {root} "
                       f"(e.g. {escaping[0].get('path')})")
    if corrupt:
        eg = ", ".join(corrupt[:3])
        skipped.append(f"{len(corrupt)} corrupt/truncated record(s) ({eg})")
    if tmps:
        skipped.append(f"{len(tmps)} incomplete *.mcap.tmp file(s)")
    if bad_lines:
        skipped.append(f"{bad_lines} unreadable line(s) in {index.name}")
    if skipped:
        warn(f"{root}: skipped " + "; ".join(skipped))
    for r in rows:
        r.setdefault("source", str(root))
        if "policy_seed" not in r and r.get("path") is not None:
            r["policy_seed"] = seed_of_path(str(r["path"]))
    return rows


def _read_records(root: Path, files: Sequence[Path]) -> tuple[list[dict], list[str]]:
    if not files:
        return [], []
    try:
        from ssr.records import RecordError, read_trial_summary
    except ImportError as e:
        raise RuntimeError(f"{root} has {len(files)} trial records but ssr.records cannot be "
                           f"imported to read them ({e})") from e
    rows, corrupt = [], []
    for f in files:
        rel = f.relative_to(root).as_posix()
        try:
            row = dict(read_trial_summary(f))
        except RecordError:
            corrupt.append(rel)
            continue
        row["path"] = rel   # where it is, never where its summary says it is
        if "policy_seed" not in row:
            row["policy_seed"] = seed_of_path(rel)
        rows.append(row)
    return rows, corrupt


def misplaced(row: dict) -> str | None:
    """Why a record's summary does not belong at its path (``path``, relative to its sweep
    folder: ``<method>/<fold>/s<k>/[<env>/]trial_NNN.mcap``), or None when it does. A path of the
    layout before policy seeds is not checked."""
    try:
        where = RunLayout.parse(str(row.get("path")))
    except ValueError:
        return None
    want = {"method": where.method, "fold": where.fold, "policy_seed": where.policy_seed, "env": where.env,
            "trial": where.trial}
    bad = [f"{k} {row.get(k)!r} (its place says {v!r})" for k, v in want.items() if str(row.get(k)) != str(v)]
    return ", ".join(bad) or None


def _inside(root: Path, rel: object) -> bool:
    """``rel`` (an index row's path) names a file inside ``root``, with no symlink on the way out."""
    if not isinstance(rel, str) or not rel:
        return True   # a row without a path (older indexes) is matched by its key instead
    p = Path(rel)
    full = (p if p.is_absolute() else root / p).resolve()
    return full.is_relative_to(root.resolve())


def _verified(root: Path, rows: list[dict], files: Sequence[Path]) -> tuple[list[dict], list[str]]:
    """The index rows checked against the records beside them: a row that disagrees with its
    record's summary (a doctored or stale index) is replaced by the record's, and counted."""
    by_path = {f.relative_to(root).as_posix(): f for f in files}
    from ssr.records import RecordError, read_trial_summary

    out, differ = [], []
    for r in rows:
        f = by_path.get(str(r.get("path")))
        if f is None:
            out.append(r)
            continue
        try:
            rec = dict(read_trial_summary(f))
        except RecordError:
            out.append(r)
            continue
        rec["path"] = r["path"]
        keys = [k for k in rec if k not in ("wall_s",) and rec.get(k) != r.get(k)]
        if keys:
            differ.append(f"{r['path']}: {keys[0]} {r.get(keys[0])!r} in the index, {rec.get(keys[0])!r} in the record")
            r = {**rec, **({"policy_seed": r["policy_seed"]} if "policy_seed" not in rec else {})}
        out.append(r)
    return out, differ


def default_runs_dir(cwd: Path | str = ".") -> Path:
    """runs/latest if it exists, else runs/ (relative to ``cwd``)."""
    latest = Path(cwd) / "runs" / "latest"
    return latest if latest.exists() else Path(cwd) / "runs"


CELL = ("profile", "method", "fold", "env", "policy_seed")


def warn_mixed_configs(df: pd.DataFrame) -> None:
    """One warning naming the cells (profile, method, fold, env, policy seed) whose trials were
    made with more than one config (the rows' ``config``: their inputs' sha256 without the trial;
    rows made before it existed have none and are not compared)."""
    if "config" not in df.columns:
        return
    have = df[df["config"].notna()]
    if have.empty:
        return
    cols = [c for c in CELL if c in have.columns]
    counts = have.groupby(cols, dropna=False)["config"].nunique()
    mixed = counts[counts > 1]
    if len(mixed):
        eg = "/".join(str(v) for v in mixed.index[0])
        warn(f"{len(mixed)} cell(s) hold trials made with different inputs (e.g. {eg}: {int(mixed.iloc[0])} "
             "configs), so their rates mix two experiments: rerun them into one out= per config")


def load_trials(runs_dirs: Iterable[Path | str] = (),
                trials_files: Iterable[Path | str] = (),
                topple_scoring: str | None = None) -> pd.DataFrame:
    """All trial rows from sweep directories and external tables, validated together.

    topple_scoring: the progress-scoring rule (:func:`validate_trials`; None: the default).
    Returns an empty frame when nothing was found (the caller reports where it looked).
    """
    frames = []
    for d in runs_dirs:
        rows = load_runs_dir(d)
        if rows:
            frames.append(validate_trials(pd.DataFrame(rows), source=str(d), topple_scoring=topple_scoring))
    frames += [read_trials_file(f, topple_scoring) for f in trials_files]
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    warn_mixed_configs(pd.concat(frames, ignore_index=True))
    if len(frames) == 1:
        return frames[0]
    return validate_trials(pd.concat(frames, ignore_index=True), source="all inputs",
                           topple_scoring=topple_scoring)


# --- scene sets ------------------------------------------------------------------------------
# Trial t of a fold is the same seeded scene for every method, env and policy seed, so a range of
# trial indices names a set of scenes. "test" is the committed set; "replication" is a second,
# disjoint set of as many scenes, run later (ssr.sweep first_trial=50 trials=50) to check that a
# finding is not a property of one set of 50 scenes.
SCENE_SETS: dict[str, range] = {"test": range(0, 50), "replication": range(50, 100)}
# Trials in neither set (a sweep of trials=200, say) form one more set rather than an error: a
# folder that builds today keeps building, and those scenes are never counted as either named set.
OTHER_SCENES = "other"
POOLED_SCENES = "pooled"  # every set present together (test + replication: 100 scenes per task)
SCENE_COL = "scenes"


def scene_set(trial: int) -> str:
    """The name of the scene set that trial index ``trial`` belongs to (OTHER_SCENES if none)."""
    return next((name for name, trials in SCENE_SETS.items() if trial in trials), OTHER_SCENES)


def scene_set_names() -> tuple[str, ...]:
    """Every set a trial can belong to, in display order (the named sets, then OTHER_SCENES)."""
    return (*SCENE_SETS, OTHER_SCENES)


def describe_scene_set(name: str) -> str:
    """One set's trial range in words, e.g. "trials 0-49"; POOLED_SCENES: "every set together"."""
    spans = {n: f"{r[0]}-{r[-1]}" for n, r in SCENE_SETS.items()}
    if name in spans:
        return f"trials {spans[name]}"
    if name == OTHER_SCENES:
        return f"trials outside {', '.join(spans.values())}"
    if name == POOLED_SCENES:
        return "every set together"
    raise ValueError(f"unknown scene set {name!r}; expected one of "
                     f"{', '.join((*scene_set_names(), POOLED_SCENES))}")


def scene_sets_present(trials: pd.DataFrame) -> list[str]:
    """The scene sets that validated rows' trial indices fall in, in display order."""
    seen = {scene_set(int(t)) for t in trials["trial"].unique()}
    return [name for name in scene_set_names() if name in seen]


def in_scene_set(trials: pd.DataFrame, name: str) -> pd.DataFrame:
    """The rows of scene set ``name`` (POOLED_SCENES: every row), index reset."""
    if name == POOLED_SCENES:
        return trials.reset_index(drop=True)
    describe_scene_set(name)  # rejects an unknown name
    return trials[trials["trial"].map(lambda t: scene_set(int(t)) == name)].reset_index(drop=True)
