"""Does a sweep reproduce? Two runs of the same trials, compared record by record (issue 21's noise floor).

    python analysis/reproduce.py RUN_A RUN_B [--out FILE.md]

RUN_A and RUN_B are sweep folders (their ``index.jsonl`` and records). Trials are matched on
(method, fold, policy_seed, trial); a pair whose fingerprints differ is not a reproduction and is
listed apart. Each matched pair is one of:

- ``identical``: the same actions at every step and the same outcome;
- ``decision``: the first differing action came from a different decision, and the line says
  which policy-demo pairs' matches moved, and how far their scores had already drifted: the
  largest difference of any pair's L2CD (float32 embedding distances) and CCD (metres) at that
  step. A tiny drift with a changed argmin is float noise meeting a near-tie;
- ``physics``: the same actions, but a different progress after one of them.
- ``outcome``: the same actions and progress, yet a different summary (a record-format change).

Where either record file is missing (a committed ``index.jsonl`` without its records), the pair is
compared on its index rows only: ``identical`` when outcome and progress sequence agree, else
``index`` with the first step where the progress sequences part.

Only the pairs' scores that the records keep are compared (SSR's ``l2cd``, ``ccd`` and ``A``
per pair); for other methods a differing action is reported without scores.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ssr.records import INDEX, read_index, read_trial  # noqa: E402

KEY = ("method", "fold", "policy_seed", "trial")


@dataclass
class Comparison:
    """One trial of both runs: ``kind`` (module docstring), the first differing ``step`` (None when
    identical) and a one-line ``detail``."""
    key: tuple
    kind: str
    step: int | None = None
    detail: str = ""
    success: tuple[bool, bool] = (False, False)


def index_rows(run: Path) -> dict[tuple, dict]:
    """{(method, fold, policy_seed, trial): row} of a run's ``index.jsonl``."""
    path = run / INDEX
    if not path.is_file():
        raise SystemExit(f"error: {path} not found: give a sweep folder (it holds {INDEX})")
    rows, bad = read_index(path)
    if bad:
        raise SystemExit(f"error: {bad[0]}; rebuild the index with `python -m ssr.sweep ...` on that out=")
    return {tuple(row.get(k) for k in KEY): row for row in rows}


def _same_action(a: dict, b: dict) -> bool:
    return all(a.get(k) == b.get(k) for k in ("primitive", "rot", "row", "col"))


def _drift(da: dict, db: dict) -> str:
    """How far two SSR decisions' per-pair scores moved, and which pairs' matches changed."""
    parts = []
    for name in ("l2cd", "ccd"):
        if isinstance(da.get(name), list) and isinstance(db.get(name), list):
            flat_a = [x for row in da[name] for x in row]
            flat_b = [x for row in db[name] for x in row]
            gaps = [abs(x - y) for x, y in zip(flat_a, flat_b) if x is not None and y is not None]
            if gaps:
                parts.append(f"max |d{name}| {max(gaps):.3g}")
    if isinstance(da.get("A"), list) and isinstance(db.get("A"), list):
        moved = [(i, j) for i, (ra, rb) in enumerate(zip(da["A"], db["A"]))
                 for j, (x, y) in enumerate(zip(ra, rb)) if x != y]
        l2a, l2b = da.get("l2cd"), db.get("l2cd")
        shown = [f"{i}.{j}" + (f" (l2cd {l2a[i][j]:.4g} -> {l2b[i][j]:.4g})" if l2a and l2b else "")
                 for i, j in moved]
        parts.append(f"matches moved in pair(s) {', '.join(shown)}" if moved else "no pair's match moved")
    if "chosen" in da and "chosen" in db:
        parts.append(f"chosen pair {da['chosen']} -> {db['chosen']}")
    if "n_tied" in da:
        parts.append(f"tied candidates {da.get('n_tied')} / {db.get('n_tied')}")
    return "; ".join(parts)


def compare_records(key: tuple, path_a: Path, path_b: Path) -> Comparison:
    """Walk two records of one trial to their first difference (module docstring)."""
    a, b = read_trial(path_a, images=False), read_trial(path_b, images=False)
    success = (bool(a.summary and a.summary.get("success")), bool(b.summary and b.summary.get("success")))
    for k, (sa, sb) in enumerate(zip(a.steps, b.steps)):
        if not _same_action(sa["action"], sb["action"]):
            da = a.decisions[k] if k < len(a.decisions) else {}
            db = b.decisions[k] if k < len(b.decisions) else {}
            return Comparison(key, "decision", k, _drift(da, db), success)
        if sa.get("progress_after") != sb.get("progress_after"):
            return Comparison(key, "physics", k, f"progress after the action {sa.get('progress_after')} vs "
                                                 f"{sb.get('progress_after')}", success)
    if len(a.steps) != len(b.steps):
        return Comparison(key, "physics", min(len(a.steps), len(b.steps)),
                          f"{len(a.steps)} vs {len(b.steps)} actions", success)
    keep = ("success", "n_actions", "max_progress", "end_reason", "progress_seq")
    if any((a.summary or {}).get(k) != (b.summary or {}).get(k) for k in keep):
        return Comparison(key, "outcome", None, "same actions, different summary", success)
    return Comparison(key, "identical", None, "", success)


def compare_rows(key: tuple, ra: dict, rb: dict) -> Comparison:
    """Two index rows of one trial, without their records (module docstring)."""
    success = (bool(ra.get("success")), bool(rb.get("success")))
    seq_a, seq_b = list(ra.get("progress_seq") or []), list(rb.get("progress_seq") or [])
    same = all(ra.get(k) == rb.get(k) for k in ("success", "n_actions", "max_progress", "end_reason"))
    if same and seq_a == seq_b:
        return Comparison(key, "identical", None, "index rows only", success)
    step = next((k for k, (x, y) in enumerate(zip(seq_a, seq_b)) if x != y), min(len(seq_a), len(seq_b)))
    return Comparison(key, "index", step, f"index rows only: {ra.get('n_actions')} vs {rb.get('n_actions')} "
                                          f"actions, {ra.get('end_reason')} vs {rb.get('end_reason')}", success)


def compare_runs(run_a: Path, run_b: Path) -> tuple[list[Comparison], list[tuple]]:
    """Every trial in both runs with equal fingerprints, compared; and the keys whose fingerprints differ."""
    rows_a, rows_b = index_rows(run_a), index_rows(run_b)
    out, other_inputs = [], []
    for key in sorted(set(rows_a) & set(rows_b), key=str):
        ra, rb = rows_a[key], rows_b[key]
        if ra.get("fingerprint") != rb.get("fingerprint"):
            other_inputs.append(key)
            continue
        path_a, path_b = run_a / ra["path"], run_b / rb["path"]
        out.append(compare_records(key, path_a, path_b) if path_a.is_file() and path_b.is_file()
                   else compare_rows(key, ra, rb))
    return out, other_inputs


def report(comparisons: list[Comparison], other_inputs: list[tuple], run_a: Path, run_b: Path) -> str:
    """Markdown: the counts per kind and per (method, fold), then one line per differing trial."""
    kinds = Counter(c.kind for c in comparisons)
    flips = sum(c.success[0] != c.success[1] for c in comparisons)
    lines = [f"# Reproduction: {run_a} vs {run_b}", "",
             f"{len(comparisons)} trials with the same fingerprint: {kinds.get('identical', 0)} identical, "
             f"{kinds.get('decision', 0)} with a different decision, {kinds.get('physics', 0)} with different "
             f"physics, {kinds.get('outcome', 0)} with a different summary only, {kinds.get('index', 0)} that differ "
             f"on their index rows (no records to say why); success differs in {flips} "
             "(the null switch's discordant pairs).", ""]
    if other_inputs:
        lines += [f"{len(other_inputs)} trials have different fingerprints (other inputs) and are left out.", ""]
    by_cell: dict[tuple, Counter] = {}
    for c in comparisons:
        by_cell.setdefault((c.key[0], c.key[1], c.key[2]), Counter())[c.kind] += 1
    lines += ["| method | fold | seed | trials | identical | decision | physics | outcome | index |",
              "|---|---|---|---|---|---|---|---|---|"]
    for (m, f, s), n in sorted(by_cell.items(), key=str):
        lines.append(f"| {m} | {f} | {s} | {sum(n.values())} | {n['identical']} | {n['decision']} | "
                     f"{n['physics']} | {n['outcome']} | {n['index']} |")
    differing = [c for c in comparisons if c.kind != "identical"]
    if differing:
        lines += ["", "| method | fold | seed | trial | kind | first differing step | success A / B | detail |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in differing:
            m, f, s, t = c.key
            lines.append(f"| {m} | {f} | {s} | {t} | {c.kind} | {c.step} | {int(c.success[0])} / {int(c.success[1])} "
                         f"| {c.detail} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_a", type=Path)
    ap.add_argument("run_b", type=Path)
    ap.add_argument("--out", type=Path, help="write the markdown here as well")
    args = ap.parse_args(argv)
    comparisons, other = compare_runs(args.run_a, args.run_b)
    if not comparisons:
        raise SystemExit(f"error: {args.run_a} and {args.run_b} share no trial with the same fingerprint")
    text = report(comparisons, other, args.run_a, args.run_b)
    print(text, end="")
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
