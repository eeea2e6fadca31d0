"""Copy a switch sweep's complete cells into a committed folder of results/switches/.

    python analysis/commit_switch.py RUN_DIR results/switches/NAME [--trials 50] [--method M ...]

A cell is one (method, profile, env, fold, policy_seed) of RUN_DIR's ``index.jsonl``. Only
cells that hold every trial 0..TRIALS-1 are copied (a sweep stopped half-way leaves the rest
for later), each row verbatim as JSON with sorted keys, trials past TRIALS left out. Rows the
destination already has are kept where they are; a row that is there with other content is an
error (two different runs would be mixed), and nothing is written. Prints what was copied and
what was left out, and why.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Sequence

from ssr.core import files as atomic
from ssr.records import INDEX, read_index

CELL = ("method", "profile", "env", "fold", "policy_seed")


class CommitError(ValueError):
    """A copy that would mix or lose trials (one line: what and where)."""


def _key(row: dict) -> tuple:
    return tuple(row.get(k) for k in CELL) + (row.get("trial"),)


def _rows(path: Path) -> list[dict]:
    """Every row of an index; CommitError at its first bad line (a commit copies nothing then)."""
    rows, bad = read_index(path, require=CELL + ("trial",))
    if bad:
        raise CommitError(f"{bad[0]}; is the index truncated?")
    return rows


def complete_cells(rows: Sequence[dict], trials: int) -> tuple[dict[tuple, list[dict]], dict[tuple, int]]:
    """({cell: its rows of trials 0..trials-1, sorted}, {incomplete cell: trials it has in range})."""
    cells: dict[tuple, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        if 0 <= r["trial"] < trials:
            cells[_key(r)[:-1]][r["trial"]] = r   # a trial run twice: the last row counts
    done = {c: [t[i] for i in range(trials)] for c, t in cells.items() if len(t) == trials}
    return done, {c: len(t) for c, t in cells.items() if c not in done}


def commit(run_dir: Path, dest: Path, trials: int = 50,
           methods: Sequence[str] = ()) -> tuple[list[tuple], dict[tuple, int]]:
    """Append ``run_dir``'s complete cells to ``dest/index.jsonl``; returns (cells copied,
    {cells left out: trials present}). Raises :class:`CommitError` before writing anything when a
    row already in ``dest`` differs from the one to copy."""
    src = run_dir / INDEX
    if not src.is_file():
        raise CommitError(f"{src}: no index; is {run_dir} a sweep's out folder?")
    rows = [r for r in _rows(src) if not methods or r["method"] in methods]
    done, partial = complete_cells(rows, trials)
    out = dest / INDEX
    have = {_key(r): r for r in _rows(out)} if out.is_file() else {}
    new, copied = [], []
    for cell in sorted(done, key=repr):
        fresh = [r for r in done[cell] if _key(r) not in have]
        for r in done[cell]:
            old = have.get(_key(r))
            if old is not None and old != r:
                raise CommitError(f"{out}: trial {r['trial']} of {dict(zip(CELL, cell))} is already "
                                  f"there with other content; copy into a new folder instead")
        if fresh:
            copied.append(cell)
            new += fresh
    if new:
        dest.mkdir(parents=True, exist_ok=True)
        text = out.read_text() if out.is_file() else ""
        if text and not text.endswith("\n"):
            text += "\n"
        atomic.write_text(out, text + "".join(json.dumps(r, sort_keys=True) + "\n" for r in new))
    return copied, partial


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("dest", type=Path)
    ap.add_argument("--trials", type=int, default=50, help="a cell is complete with trials 0..N-1")
    ap.add_argument("--method", action="append", default=[], help="copy only these methods")
    args = ap.parse_args(argv)
    try:
        copied, partial = commit(args.run_dir, args.dest, args.trials, args.method)
    except (CommitError, OSError) as e:
        print(f"commit_switch: {e}", file=sys.stderr)
        return 2
    for cell in copied:
        print(f"copied {dict(zip(CELL, cell))}")
    for cell, n in sorted(partial.items(), key=repr):
        print(f"left out (incomplete, {n} of {args.trials} trials): {dict(zip(CELL, cell))}")
    if not copied:
        print(f"nothing new to copy into {args.dest / INDEX}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
