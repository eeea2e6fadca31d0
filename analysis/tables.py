"""Tables 2, 4 and 5 (and Figure 6) from per-trial records, next to the paper's values.

    python analysis/tables.py [RUNS_DIR ...] [--trials FILE] [--format markdown|latex|csv|json]
                              [--out DIR]

RUNS_DIR defaults to runs/latest if it exists, else runs/. Table 2: per task x method x env;
Table 4: per method x env, averaged over tasks (rules in analysis/metrics.py); Table 5: SSR-CCD
on every env other than "sim" ("sim-to-real proxy" for "shifted", "real" otherwise). Paper
values are attached to sim rows (Tables 2, 4) and non-sim rows (Table 5); diff = ours - paper.
markdown/latex show formatted cells; csv/json give the numeric rows. Exact McNemar tests
(Holm-corrected over all of them) compare ssr_ccd with ssr_l2cd and transporter, per task and
pooled, on trials matched by (task, env, trial).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Callable, Optional, Sequence

if __package__ in (None, ""):  # run as a script: import from the repo root, not analysis/
    _HERE = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
    sys.path.insert(0, str(_HERE.parent))

import pandas as pd  # noqa: E402

from analysis import metrics, paper  # noqa: E402
from analysis.io import (AnalysisWarning, TrialDataError, default_runs_dir,  # noqa: E402
                         load_trials, validate_trials, warn)

METHOD_ORDER = ("transporter", "ssr_l2cd", "ssr_ccd", "spot_q", "oracle", "random")
TASK_ORDER = ("stack", "unstack", "row", "vertical_square", "average")
ENV_ORDER = ("sim", "shifted", "real")
COMPARISONS = (("ssr_ccd", "ssr_l2cd"), ("ssr_ccd", "transporter"))
SIM = "sim"
SWEEP_HINT = "python -m ssr.sweep method=ssr_ccd fold=all"
EXT = {"markdown": "md", "latex": "tex", "csv": "csv", "json": "json"}


def _rank(values: pd.Series, order: Sequence[str]) -> pd.Series:
    """Sort key: known names in paper order, then the rest alphabetically."""
    return values.map(lambda v: f"{order.index(v) if v in order else len(order):03d}{v}")


def _sorted(df: pd.DataFrame, cols: Sequence[str]) -> pd.DataFrame:
    keys = {"method": METHOD_ORDER, "task": TASK_ORDER, "env": ENV_ORDER}
    return df.sort_values(list(cols), key=lambda s: _rank(s, keys[s.name]) if s.name in keys
                          else s, kind="stable").reset_index(drop=True)


def _finite(v: object) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def _with_paper(row: dict, values: dict) -> dict:
    for k, p in values.items():
        row[f"paper_{k}"] = p
        row[f"diff_{k}"] = row[k] - p if _finite(p) and _finite(row.get(k)) else None
    return row


def build_table2(trials: pd.DataFrame) -> pd.DataFrame:
    """Per (method, task, env) Table 2 values; paper values on sim rows."""
    rows = []
    for r in metrics.summarize_trials(trials).to_dict("records"):
        ref = paper.table2_values(r["method"], r["task"]) if r["env"] == SIM \
            else dict.fromkeys(paper.TABLE2_KEYS)
        rows.append(_with_paper(dict(r, method_label=paper.METHOD_LABELS.get(r["method"])), ref))
    return _sorted(pd.DataFrame(rows), ["env", "task", "method"])


def _average_row(cells: pd.DataFrame, rows: pd.DataFrame) -> dict:
    avg = metrics.average_over_tasks(cells)
    ts, ann = float(rows["train_steps"].mean()), float(rows["annotated_actions"].mean())
    return dict(avg, train_steps=ts, annotated_actions=ann,
                **metrics.efficiency_columns(avg["success_rate"], avg["progress"], ts, ann))


def build_table4(trials: pd.DataFrame, table2: Optional[pd.DataFrame] = None) -> pd.DataFrame:
    """Per (method, env): averages over tasks of Table 2, costs and efficiency columns."""
    trials = validate_trials(trials)
    t2 = build_table2(trials) if table2 is None else table2
    rows = []
    for (m, e), cells in t2.groupby(["method", "env"], sort=False):
        own = trials[(trials["method"] == m) & (trials["env"] == e)]
        row = dict(method=m, method_label=paper.METHOD_LABELS.get(m), env=e,
                   **_average_row(cells, own))
        ref = paper.table4_values(m) if e == SIM else dict.fromkeys(paper.TABLE4_KEYS)
        rows.append(_with_paper(row, ref))
    return _sorted(pd.DataFrame(rows), ["env", "method"]) if rows else pd.DataFrame()


def setting_label(env: str) -> str:
    """Table 5's label for an env: the "shifted" env is only a proxy for a real cell."""
    return "sim-to-real proxy" if env == "shifted" else "real"


def build_table5(trials: pd.DataFrame, table2: Optional[pd.DataFrame] = None) -> pd.DataFrame:
    """SSR-CCD per task and averaged, on every env other than sim, next to Table 5."""
    trials = validate_trials(trials)
    t2 = build_table2(trials) if table2 is None else table2
    rows = []
    for e, cells in t2[(t2["method"] == "ssr_ccd") & (t2["env"] != SIM)].groupby("env", sort=False):
        for r in cells.to_dict("records"):
            ref = paper.table5_values(r["task"])
            rows.append(_with_paper(dict(r, setting=setting_label(e)), ref))
        own = trials[(trials["method"] == "ssr_ccd") & (trials["env"] == e)]
        avg = dict(method="ssr_ccd", method_label=paper.METHOD_LABELS["ssr_ccd"], task="average",
                   env=e, setting=setting_label(e), **_average_row(cells, own))
        avg = {k: v for k, v in avg.items() if k not in paper.EFFICIENCY_KEYS and k != "tasks"}
        rows.append(_with_paper(avg, paper.table5_values("average")))
    cols = list(t2.columns) + ["setting"]
    return _sorted(pd.DataFrame(rows, columns=cols), ["env", "task"])


def paired_comparisons(trials: pd.DataFrame) -> pd.DataFrame:
    """Exact McNemar, ssr_ccd vs each baseline, per (env, task) and pooled ("all"), Holm-adjusted.

    b10: pairs where ssr_ccd succeeded and the baseline failed; b01 the reverse.
    """
    trials, key, rows = validate_trials(trials), ["task", "env", "trial"], []
    for a, b in COMPARISONS:
        A, B = (trials[trials["method"] == m][key + ["success", "seed"]] for m in (a, b))
        if A.empty or B.empty:
            continue
        if A.duplicated(key).any() or B.duplicated(key).any():
            warn(f"cannot pair {a} with {b}: several rows share a (task, env, trial)")
            continue
        pairs = A.merge(B, on=key, suffixes=("_a", "_b"))
        if (pairs["seed_a"] != pairs["seed_b"]).any():
            warn(f"{a} vs {b}: {int((pairs['seed_a'] != pairs['seed_b']).sum())} matched trials "
                 "have different seeds (not the same scenes)")
        groups = [(e, t, g) for (e, t), g in pairs.groupby(["env", "task"], sort=False)]
        groups += [(e, "all", g) for e, g in pairs.groupby("env", sort=False)]
        for e, t, g in groups:
            b01, b10, p = metrics.mcnemar_exact(g["success_a"].to_numpy(),
                                                g["success_b"].to_numpy())
            rows.append(dict(method_a=a, method_b=b, env=e, task=t, pairs=len(g),
                             success_a=int(g["success_a"].sum()),
                             success_b=int(g["success_b"].sum()), b01=b01, b10=b10, p=p))
    out = pd.DataFrame(rows)
    if not out.empty:
        out["p_holm"] = metrics.holm(out["p"].to_numpy())
    return out


# --- rendering -------------------------------------------------------------------------------
def _f(v: object, spec: str = ".2f") -> str:
    if not _finite(v):
        return "n/a"
    v = float(v)
    if spec == "g" and v != 0 and abs(v) < 0.01:
        return f"{v:.2g}"
    return f"{v:.3g}" if spec == "g" else format(v, spec)


def _vs(row: dict, key: str, fmt: Callable[[object], str], se: bool = False) -> str:
    p = row.get(f"paper_{key}")
    if not _finite(p):
        return ""
    ref = fmt(p) + (f" ± {fmt(row['paper_progress_se'])}" if se and _finite(
        row.get("paper_progress_se")) else "")
    d = row.get(f"diff_{key}")
    return f" (paper {ref}, Δ {'+' if _finite(d) and d >= 0 else ''}{fmt(d)})"


def _cells(row: dict, wide: bool) -> dict:
    f2, averaged = _f, wide or row.get("task") == "average"
    trials = (f"{row['successes']}/{row['trials']} · {f2(row['success_rate'])} "
              f"[{f2(row['success_ci_low'])}, {f2(row['success_ci_high'])}]")
    if row.get("task") == "unstack":
        rec = "–"
    elif not _finite(row["recovery"]):
        rec = "no reversals"
    elif averaged:  # a mean of per-task ratios: pooled counts would not match it
        rec = f2(row["recovery"])
    else:
        rec = f"{f2(row['recovery'])} ({row['recovered']}/{row['reversal_trials']})"
    out = {"Trials": trials + _vs(row, "success_rate", f2),
           "Action Efficiency": f2(row["action_efficiency"]) + _vs(row, "action_efficiency", f2),
           "Progress": f"{f2(row['progress'])} ± {f2(row['progress_se'])}"
                       + _vs(row, "progress", f2, se=True),
           "Recoveries": rec + _vs(row, "recovery", f2)}
    if wide:
        money = lambda v: _f(v, ",.0f")  # noqa: E731
        out["Train Steps"] = money(row["train_steps"]) + _vs(row, "train_steps", money)
        out["Annotated Actions"] = (money(row["annotated_actions"])
                                    + _vs(row, "annotated_actions", money))
        g = lambda v: _f(v, "g")  # noqa: E731
        for key, label in (("success_per_train_step", "Trials/(Train Steps+1)"),
                           ("progress_per_train_step", "Prog./(Train Steps+1)"),
                           ("success_per_annotated_action", "Trials/Ann. Actions"),
                           ("progress_per_annotated_action", "Prog./Ann. Actions")):
            out[label] = g(row[key]) + _vs(row, key, g)
    return out


def display_table(df: pd.DataFrame, which: str) -> pd.DataFrame:
    """Formatted text cells of a numeric table ("table2", "table4" or "table5")."""
    lead = {"table2": ["task", "method", "env"], "table4": ["method", "env", "n_tasks"],
            "table5": ["setting", "env", "task"]}[which]
    rows = []
    for r in df.to_dict("records"):
        r = dict(r, n_tasks=r.get("tasks"))
        head = {k.replace("_", " ").title(): r[k] for k in lead}
        rows.append(head | _cells(r, which == "table4"))
    return pd.DataFrame(rows)


def display_comparisons(cmp: pd.DataFrame) -> pd.DataFrame:
    """Formatted paired-test rows."""
    return pd.DataFrame([{"Comparison": f"{r['method_a']} vs {r['method_b']}", "Env": r["env"],
                          "Task": r["task"], "Pairs": r["pairs"],
                          "Successes": f"{r['success_a']} vs {r['success_b']}",
                          "b10 (A only)": r["b10"], "b01 (B only)": r["b01"],
                          "p": f"{r['p']:.3g}", "p (Holm)": f"{r['p_holm']:.3g}"}
                         for r in cmp.to_dict("records")])


def jsonable(v: object) -> object:
    """Python/numpy scalars and containers -> JSON values; NaN/inf -> None."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return None if v is pd.NA else v


def records(df: pd.DataFrame) -> list[dict]:
    """A numeric table as JSON-ready row objects (the tasks count is named n_tasks)."""
    return [jsonable({("n_tasks" if k == "tasks" else k): v for k, v in r.items()})
            for r in df.to_dict("records")]


def render(df: pd.DataFrame, fmt: str, which: str) -> str:
    """One table as markdown, latex (escaped) or csv text."""
    if fmt == "csv":
        return pd.DataFrame(records(df)).to_csv(index=False)
    shown = display_comparisons(df) if which == "comparisons" else display_table(df, which)
    if fmt == "latex":
        return shown.to_latex(index=False, escape=True)
    return shown.to_markdown(index=False, disable_numparse=True)


TITLES = {"table2": "Table 2: per-task test metrics",
          "table4": "Table 4: averages over tasks, costs and efficiency (means of the per-task "
                    "values; progress SE = sqrt(sum SE_t^2)/T; Wilson interval at n = all "
                    "trials; costs are means over trials)",
          "table5": "Table 5: SSR-CCD off the nominal sim (real / sim-to-real proxy)",
          "comparisons": "Paired exact McNemar tests on success (Holm-adjusted)"}


def build_all(trials: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """All tables and the paired comparisons from per-trial rows."""
    trials = validate_trials(trials)
    t2 = build_table2(trials)
    return {"table2": t2, "table4": build_table4(trials, t2), "table5": build_table5(trials, t2),
            "comparisons": paired_comparisons(trials)}


def _parse(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dirs", nargs="*", type=Path, help="sweep directories")
    ap.add_argument("--trials", action="append", default=[], type=Path,
                    help="external per-trial table (.csv or .parquet); repeatable")
    ap.add_argument("--format", choices=list(EXT), default="markdown")
    ap.add_argument("--out", type=Path, help="write table files and figure6.png here")
    return ap.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parse(argv)
    dirs = list(args.runs_dirs) or ([] if args.trials else [default_runs_dir()])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnalysisWarning)  # warn() already wrote them to stderr
        try:
            trials = load_trials(dirs, args.trials)
        except (TrialDataError, RuntimeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        if trials.empty:
            looked = ", ".join(str(p.resolve()) for p in dirs + args.trials)
            print(f"error: no trial records found in {looked} (looked for index.jsonl and "
                  f"trial_*.mcap). Produce runs with: {SWEEP_HINT}", file=sys.stderr)
            return 2
        tables = build_all(trials)
    _emit(tables, args.format, args.out)
    from analysis.figure import write_figure6
    out = args.out or (dirs[0] if dirs else args.trials[0].parent)
    print(f"wrote {write_figure6(tables['table4'], Path(out) / 'figure6.png')}", file=sys.stderr)
    return 0


def _emit(tables: dict[str, pd.DataFrame], fmt: str, out: Optional[Path]) -> None:
    names = ["table2", "table4", "table5"] + (["comparisons"] if not tables["comparisons"].empty
                                              else [])
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for n in names:
            path = out / f"{n}.{EXT[fmt]}"
            if fmt == "json":
                path.write_text(json.dumps(records(tables[n]), allow_nan=False, indent=1) + "\n")
            else:
                path.write_text(render(tables[n], fmt, n) if not tables[n].empty else "")
    if fmt == "json":
        print(json.dumps({n: records(tables[n]) for n in names[:3]}, allow_nan=False, indent=1))
        if len(names) > 3:
            print(render(tables["comparisons"], "markdown", "comparisons"), file=sys.stderr)
        return
    for n in names:
        text = render(tables[n], fmt, n) if not tables[n].empty else "(no rows)"
        print(f"{'%' if fmt == 'latex' else '#'} {TITLES[n]}\n{text}\n")


if __name__ == "__main__":
    sys.exit(main())
