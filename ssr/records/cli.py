"""``python -m ssr.record info FILE`` (metadata and summary; exit 3 when unfinished) and ``recover FILE
[--out OUT]`` (the complete chunks into a new, finished MCAP; exit 3 when the source was truncated,
1 when nothing was recovered). A file that is not a record is one line on stderr and exit 2."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ssr.records.integrity import file_problem, recovered_path, write_recovered
from ssr.records.reader import read_trial


def main(argv: list[str] | None = None) -> int:
    from ssr import records  # the package, fully imported by now: its docstring's first line is the description

    p = argparse.ArgumentParser(prog="python -m ssr.record", description=records.__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("info", help="print metadata and summary").add_argument("file")
    rec_p = sub.add_parser("recover", help="write the complete chunks of FILE to a new, finished MCAP")
    rec_p.add_argument("file")
    rec_p.add_argument("--out", help="output file (default: FILE's name with .recovered.mcap, beside it)")
    args = p.parse_args(argv)
    problem = file_problem(args.file)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.cmd == "info":
        rec = read_trial(args.file, recover=True, images=False)
        status = "complete" if rec.complete else f"INCOMPLETE ({rec.error or 'no summary as last message'})"
        print(f"{args.file}: {status}; {rec.n_messages} messages, {len(rec.steps)} steps, "
              f"{len(rec.decisions)} decisions")
        print(json.dumps({"metadata": rec.metadata, "summary": rec.summary}, indent=2))
        return 0 if rec.complete else 3
    out = Path(args.out) if args.out else recovered_path(args.file)
    if out.exists() and out.resolve() == Path(args.file).resolve():
        print(f"error: --out {out} is the file being recovered; give another name", file=sys.stderr)
        return 2
    if out.is_dir():
        print(f"error: --out {out} is a folder; give a file name", file=sys.stderr)
        return 2
    if not out.parent.is_dir():
        print(f"error: --out {out}: the folder {out.parent} does not exist; create it or give another path",
              file=sys.stderr)
        return 2
    try:
        n, complete = write_recovered(args.file, out)
    except OSError as e:   # read-only folder, full disk
        print(f"error: cannot write {out} ({e.strerror or e}); give --out in a folder you can write",
              file=sys.stderr)
        return 1
    print(f"{out}: {n} messages recovered ({'source was complete' if complete else 'source was truncated'})")
    return 0 if complete else (3 if n else 1)
