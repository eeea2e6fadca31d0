"""The report's inputs: its rows (through ``analysis.loading``), the records and files beside them,
and the copies it makes of them into its own folder (``analysis/report.py``).

One rule for every file the report reads, embeds or links (issue 23): it lies inside the runs
folder its row came from, or inside the checkpoints folder (:func:`inside`, symlinks followed).
Rows from ``--trials`` tables get no media, since their paths name no folder that was given.

A runs folder is one of
- a sweep (``trial_NNN.mcap`` records, with or without a fresh ``index.jsonl``): what
  ``analysis.loading.load_runs_dir`` reads;
- an index only (``results/cpu``: the committed ``index.jsonl``, its records not committed): the
  rows come from the index, and records copied beside it under ``examples/`` are matched to their
  rows by key and fingerprint;
- a folder of example records (``results/cpu/examples``): no index and no ``trial_NNN.mcap``,
  only records named ``<method>-<fold>-<trial>.mcap`` (:data:`EXAMPLE_NAME`), which
  ``analysis.loading`` does not read; their summaries are the rows, checked against their names.
"""
from __future__ import annotations

import os
import re
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence
from urllib.parse import quote

import pandas as pd

from analysis import loading
from analysis.loading import TrialDataError, warn
from ssr.records import RunLayout

EXAMPLE_NAME = re.compile(r"(?P<method>.+)-(?P<fold>[^-]+)-(?P<trial>\d+)\.mcap")
EXAMPLES_DIR = "examples"   # example records beside a committed index
IDENTITY = ("method", "fold", "env", "policy_seed", "trial")


def inside(path: Path | str, root: Path | str) -> Path | None:
    """``path`` resolved (symlinks followed) when it is a regular file inside ``root``, else None."""
    try:
        full = Path(path).resolve(strict=True)
        base = Path(root).resolve(strict=True)
    except (OSError, RuntimeError):
        return None
    return full if full.is_file() and full.is_relative_to(base) else None


def _key(row: dict) -> tuple:
    seed = row.get("policy_seed")
    return (str(row.get("method")), str(row.get("fold")), str(row.get("env") or "sim"),
            int(seed) if str(seed).isdigit() else 0, int(row["trial"]) if str(row.get("trial")).isdigit() else -1)


@dataclass
class Example:
    """One example record: its file, its summary row, and the index row it is the record of."""

    file: Path
    row: dict
    matched: bool = False


@dataclass
class Source:
    """One input of the report: a runs folder or a ``--trials`` table."""

    path: Path
    kind: str                     # "sweep", "index", "examples" or "table"
    label: str                    # its copies go to DIR/files/<label>/
    n_rows: int = 0
    n_records: int = 0            # trial_NNN.mcap records (sweep) or example records (examples)
    examples: list[Example] = field(default_factory=list)

    @property
    def is_folder(self) -> bool:
        return self.kind != "table"


def example_files(folder: Path) -> list[Path]:
    """Records named ``<method>-<fold>-<trial>.mcap`` directly in ``folder`` and inside it, sorted."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.mcap") if EXAMPLE_NAME.fullmatch(p.name)
                  and RunLayout.trial_of(p) is None and inside(p, folder))


def read_examples(folder: Path) -> tuple[list[Example], list[str]]:
    """The example records of ``folder`` with their summary rows (``path``: the file's name in
    the folder, ``sweep_path``: where the sweep wrote it), and why others were skipped."""
    from ssr.records import RecordError, read_trial_summary

    out, skipped = [], []
    for f in example_files(folder):
        try:
            row = dict(read_trial_summary(f))
        except (RecordError, OSError) as e:
            skipped.append(f"{f.name} ({str(e).splitlines()[0][:80]})")
            continue
        m = EXAMPLE_NAME.fullmatch(f.name)
        bad = [f"{k} {row.get(k)!r}" for k, v in (("method", m["method"]), ("fold", m["fold"]))
               if str(row.get(k)) != v]
        if str(row.get("trial")) != str(int(m["trial"])):
            bad.append(f"trial {row.get('trial')!r}")
        if bad:
            skipped.append(f"{f.name} (its summary says {', '.join(bad)})")
            continue
        row["sweep_path"], row["path"], row["source"] = row.get("path"), f.name, str(folder)
        out.append(Example(f, row))
    return out, skipped


def _labels(paths: Sequence[Path]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for p in paths:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", p.resolve().name or "runs").strip("._") or "runs"
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}-{seen[name]}")
    return out


def load(dirs: Sequence[Path], trials_files: Sequence[Path], topple_scoring: str | None = None
         ) -> tuple[pd.DataFrame | None, int, list[Source]]:
    """(validated trial rows, 0, the sources), or (None, exit code, []) after one line on stderr.

    As ``analysis.tables.load_or_explain``, and a folder that holds example records only is read
    from those (module docstring).
    """
    frames, sources = [], []
    labels = _labels(list(dirs) + list(trials_files))
    try:
        for d, label in zip(dirs, labels):
            rows = loading.load_runs_dir(d)
            n_files = len(loading.trial_files(d)) if d.is_dir() else 0
            src = Source(Path(d), "sweep" if n_files else "index", label, n_records=n_files)
            if rows:
                src.examples, skipped = read_examples(Path(d) / EXAMPLES_DIR)
            else:
                src.examples, skipped = read_examples(Path(d))
                src.kind, src.n_records = "examples", len(src.examples)
                rows = [e.row for e in src.examples]
                for e in src.examples:
                    e.matched = True
            if skipped:
                warn(f"{d}: skipped {len(skipped)} example record(s): {'; '.join(skipped[:3])}")
            if rows:
                src.n_rows = len(rows)
                frames.append(loading.validate_trials(pd.DataFrame(rows), source=str(d),
                                                      topple_scoring=topple_scoring))
                sources.append(src)
        for f, label in zip(trials_files, labels[len(dirs):]):
            frames.append(loading.read_trials_file(f, topple_scoring))
            sources.append(Source(Path(f), "table", label, n_rows=len(frames[-1])))
    except (TrialDataError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return None, 1, []
    if not frames:
        looked = ", ".join(str(Path(p).resolve()) for p in list(dirs) + list(trials_files))
        print(f"error: no trial records found in {looked} (looked for index.jsonl, trial_*.mcap "
              "and <method>-<fold>-<trial>.mcap). Produce runs with: python -m ssr.sweep "
              "method=ssr_ccd fold=all", file=sys.stderr)
        return None, 2, []
    both = pd.concat(frames, ignore_index=True)
    loading.warn_mixed_configs(both)
    trials = frames[0] if len(frames) == 1 else loading.validate_trials(
        both, source="all inputs", topple_scoring=topple_scoring)
    return trials, 0, sources


def folder_sources(sources: Sequence[Source]) -> dict[str, Source]:
    """{str(path): source} of the runs folders (the rows' ``source`` column names them)."""
    return {str(s.path): s for s in sources if s.is_folder}


def row_record(row: dict, sources: dict[str, Source]) -> tuple[Path | None, Source | None]:
    """(the row's MCAP record, its source), the record inside the runs folder the row came from;
    an index row without its record gets the example record matched to it; (None, source) when
    it has none, (None, None) for rows of ``--trials`` tables."""
    src = sources.get(str(row.get("source")))
    if src is None:
        return None, None
    rel = row.get("path")
    if isinstance(rel, str) and rel:
        p = Path(rel)
        rec = inside(p if p.is_absolute() else src.path / p, src.path)
        if rec is not None:
            return rec, src
    if src.kind != "examples":
        ex = example_for(row, src)
        if ex is not None and (rec := inside(ex.file, src.path)) is not None:
            return rec, src
    return None, src


def example_for(row: dict, src: Source) -> Example | None:
    """The example record of ``src`` that is this row's: same key, same fingerprint (when both
    have one)."""
    key = _key(row)
    for ex in src.examples:
        if _key(ex.row) != key:
            continue
        a, b = row.get("fingerprint"), ex.row.get("fingerprint")
        if isinstance(a, str) and isinstance(b, str) and a != b:
            continue
        ex.matched = True
        return ex
    return None


def beside_inside(record: Path, ext: str, root: Path) -> Path | None:
    """``<record>.<ext>`` or ``<stem>.<ext>`` next to a record and inside ``root``."""
    for p in (record.with_name(record.name + ext), record.with_suffix(ext)):
        if (q := inside(p, root)) is not None:
            return q
    return None


class Assets:
    """Copies of the files the page links, under ``out`` (hard links where the file system allows),
    so that the folder can be zipped and opened elsewhere; hrefs relative to ``out``."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.n_copied = 0
        self.bytes = 0

    def add(self, src: Path, rel: str | Path) -> str:
        """Copy ``src`` to ``out/rel`` (``rel`` relative, never leaving ``out``) and return its href."""
        rel = Path(rel)
        if rel.is_absolute() or ".." in rel.parts:
            raise ValueError(f"{rel}: not a path inside the report folder")
        dest = self.out / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        if not (dest.exists() and os.path.samefile(src, dest)):
            st = src.stat()
            if not (dest.is_file() and not dest.is_symlink() and dest.stat().st_size == st.st_size
                    and dest.stat().st_mtime_ns == st.st_mtime_ns):
                if dest.exists() or dest.is_symlink():
                    dest.unlink()
                try:
                    os.link(src, dest)
                except OSError:
                    shutil.copy2(src, dest)
            self.n_copied += 1
            self.bytes += src.stat().st_size
        return href(rel)


def href(rel: str | Path) -> str:
    """A relative path as a URL (``/``-separated, each part percent-encoded)."""
    return quote(Path(rel).as_posix(), safe="/-_.~")


def file_rel(src: Source, path: Path) -> Path:
    """Where a file of a runs folder goes in the report: ``files/<label>/<its path in the folder>``."""
    return Path("files") / src.label / Path(path).resolve().relative_to(src.path.resolve())
