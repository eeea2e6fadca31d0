"""Numeric tables (analysis/tables.py) -> text: markdown, LaTeX, one tidy CSV, JSON.

Shown tables: table2, table4 (results), table4_costs (costs and efficiency; the same Table 4
rows), table5, comparisons and orderings. markdown shows formatted cells with the paper's value
and the difference beside ours; latex is the paper-ready layout of analysis/latex.py (one
``table`` environment per table, parts of each metric in their own columns). csv is one long
table (:data:`LONG_COLUMNS`: one value per row, ``policy_seed`` set on per-seed values,
``seed_sd`` as ``<metric>_seed_sd``; the comparisons with method "A vs B"; the orderings with
method "A > B" and the fields of orderings.json as metrics, the per-seed lists one row per
seed, booleans as 1/0) that ``pd.read_csv`` reads. json holds every numeric row of every table,
the comparisons, the orderings and the warnings. Every registered metric
(``analysis.metrics.METRICS``) is a column of the results tables (its cell: :func:`metric_cell`)
and rows of the long table.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Sequence

import pandas as pd

from analysis import metrics, paper
from analysis.orderings import SIM_ENV, display_orderings
from ssr.core import files as atomic

EXT = {"markdown": "md", "latex": "tex", "csv": "csv", "json": "json"}
SHOWN = ("table2", "table4", "table4_costs", "table5", "comparisons", "orderings")
OPTIONAL = ("comparisons", "orderings")  # not written when empty
LONG_COLUMNS = ("table", "method", "fold", "env", "profile", "policy_seed", "metric", "value",
                "ci_low", "ci_high", "paper")
TITLES = {
    "table2": "Table 2: per-task test metrics",
    "table4": "Table 4 (results): averages over tasks (means of the per-task values; one seed: "
              "progress SE = sqrt(sum SE_t^2)/T, Wilson interval at n = all trials; several "
              "seeds: crossed seed x scene bootstrap)",
    "table4_costs": "Table 4 (costs): training and annotation costs (means over trials) and "
                    "efficiency",
    "table5": "Table 5: SSR-CCD off the nominal sim (real / sim-to-real proxy)",
    "comparisons": "Paired exact tests on success: McNemar, by scene with several seeds (Holm-adjusted)",
    "orderings": "The paper's orderings between methods, per policy seed (sim success, same scenes)",
}
_COST_METRICS = ("train_steps", "annotated_actions") + paper.EFFICIENCY_KEYS
_CMP_METRICS = ("pairs", "seeds", "success_a", "success_b", "b10", "b01", "p", "p_holm")
_ORDER_METRICS = ("holds_every_seed", "holds_on_mean", "paper_a", "paper_b")  # one per row
_ORDER_SEED_METRICS = ("successes_a", "successes_b", "trials", "holds")  # one per seed
_TEX = {"·": r"$\cdot$", "±": r"$\pm$", "Δ": r"$\Delta$", "–": "--", "—": "---", "†": r"$^\dagger$",
        "−": "$-$"}


def _finite(v: object) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def _f(v: object, spec: str = ".2f") -> str:
    if not _finite(v):
        return "n/a"
    v = float(v)
    if spec == "g" and v != 0 and abs(v) < 0.01:
        return f"{v:.2g}"
    return f"{v:.3g}" if spec == "g" else format(v, spec)


def _vs(row: dict, key: str, fmt: Callable[[object], str], se: str | None = None) -> str:
    """The text after our ``key``: " (paper P, Δ D)", P +- the paper's ``se`` if it has one."""
    p = row.get(f"paper_{key}")
    if not _finite(p):
        return ""
    ref = fmt(p) + (f" ± {fmt(row[f'paper_{se}'])}" if se and _finite(
        row.get(f"paper_{se}")) else "")
    d = row.get(f"diff_{key}")
    return f" (paper {ref}, Δ {'+' if _finite(d) and d >= 0 else ''}{fmt(d)})"


def _ci(row: dict, low: str, high: str) -> str:
    lo, hi = row.get(low), row.get(high)
    return f" [{_f(lo)}, {_f(hi)}]" if _finite(lo) and _finite(hi) else ""


def metric_cell(row: dict, metric: metrics.Metric) -> str:
    """One metric's text in a Table 2/4/5 row (``metric.shown``), with the paper's value."""
    value, task = row.get(metric.name), row.get("task")
    if task in metric.not_for:
        text = "–"
    elif metric.missing and not _finite(value):
        text = metric.missing
    else:
        averaged = task in (None, "average")
        template = (metric.shown_average or metric.shown) if averaged else metric.shown
        interval = _ci(row, *metric.ci_columns) if metric.ci_columns else ""
        se = _f(row.get(metric.se)) if metric.se else ""
        text = template.format_map(dict(row, value=_f(value), interval=interval, se=se))
    return text + _vs(row, metric.name, _f, se=metric.se)


def _result_cells(row: dict) -> dict:
    cells = {m.label: metric_cell(row, m) for m in metrics.METRICS.values()}
    cells["Tie Rate"] = _f(row["tie_rate"]) if _finite(row.get("tie_rate")) else "–"
    return cells


def _cost_cells(row: dict) -> dict:
    money = lambda v: _f(v, ",.0f")  # noqa: E731
    g = lambda v: _f(v, "g")  # noqa: E731
    out = {"Train Steps": money(row["train_steps"]) + _vs(row, "train_steps", money),
           "Annotated Actions": money(row["annotated_actions"])
                                + _vs(row, "annotated_actions", money)}
    for key, label in (("success_per_train_step", "Trials/(Train Steps+1)"),
                       ("progress_per_train_step", "Prog./(Train Steps+1)"),
                       ("success_per_annotated_action", "Trials/Ann. Actions"),
                       ("progress_per_annotated_action", "Prog./Ann. Actions")):
        out[label] = g(row[key]) + _vs(row, key, g)
    return out


def _seeds_cell(row: dict) -> str:
    sd = (row.get("seed_sd") or {}).get("success_rate")
    return f"{row['seeds']}" + (f" (SD {_f(sd)})" if _finite(sd) else "")


def display_table(df: pd.DataFrame, which: str) -> pd.DataFrame:
    """Formatted text cells of a numeric table: "table2", "table4", "table4_costs", "table5".

    A "Seeds" column (count and the across-seed SD of success) appears when a row has several.
    """
    lead = {"table2": ["task", "method", "env", "profile"],
            "table4": ["method", "env", "profile", "n_tasks"],
            "table4_costs": ["method", "env", "profile"],
            "table5": ["setting", "env", "profile", "task"]}[which]
    many = which != "table4_costs" and not df.empty and (df["seeds"] > 1).any()
    rows = []
    for r in df.to_dict("records"):
        r = dict(r, n_tasks=r.get("tasks"))
        head = {k.replace("_", " ").title(): r[k] for k in lead}
        if many:
            head["Seeds"] = _seeds_cell(r)
        rows.append(head | (_cost_cells(r) if which == "table4_costs" else _result_cells(r)))
    return pd.DataFrame(rows)


def display_comparisons(cmp: pd.DataFrame) -> pd.DataFrame:
    """Formatted paired-test rows."""
    return pd.DataFrame([{"Comparison": f"{r['method_a']} vs {r['method_b']}", "Env": r["env"],
                          "Profile": r["profile"], "Task": r["task"], "Pairs": r["pairs"],
                          "Successes": f"{r['success_a']} vs {r['success_b']}",
                          "b10 (A only)": r["b10"], "b01 (B only)": r["b01"],
                          "p": f"{r['p']:.3g}", "p (Holm)": f"{r['p_holm']:.3g}"}
                         for r in cmp.to_dict("records")])


def shown_frame(tables: dict[str, pd.DataFrame], name: str) -> pd.DataFrame:
    """The formatted frame of one SHOWN table (empty when it has no rows)."""
    df = tables["table4" if name == "table4_costs" else name]
    if df.empty:
        return pd.DataFrame()
    if name == "orderings":
        return display_orderings(df)
    return display_comparisons(df) if name == "comparisons" else display_table(df, name)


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


def render(shown: pd.DataFrame, fmt: str = "markdown") -> str:
    """One formatted frame as markdown text (latex: analysis/latex.py lays out the tables)."""
    if shown.empty:
        return "(no rows)\n"
    return shown.to_markdown(index=False, disable_numparse=True) + "\n"


# --- the tidy long table ---------------------------------------------------------------------
def _result_metrics() -> tuple[str, ...]:
    """The long table's result rows: the counts, each metric's value, SE and counts, tie rate."""
    return ("trials", "successes", "seeds",
            *(c for m in metrics.METRICS.values()
              for c in (m.name, *((m.se,) if m.se else ()), *(c for c, _ in m.counts))),
            "tie_rate")


def _long(df: pd.DataFrame, table: str, keys: Sequence[str], with_seeds: bool) -> list[dict]:
    ci = {m.name: m.ci_columns for m in metrics.METRICS.values() if m.ci_columns}
    out = []
    for r in df.to_dict("records"):
        base = dict(table=table, method=r["method"], fold=r.get("task", "average"),
                    env=r["env"], profile=r["profile"], policy_seed=None)
        for m in keys:
            if m not in r:
                continue
            low, high = ci.get(m, (None, None))
            out.append(base | dict(metric=m, value=r[m],
                                   ci_low=r.get(low) if low else None,
                                   ci_high=r.get(high) if high else None,
                                   paper=r.get(f"paper_{m}")))
        if not with_seeds:
            continue
        for s, vals in (r.get("seed_values") or {}).items():
            out += [base | dict(policy_seed=int(s), metric=m, value=vals.get(m))
                    for m in metrics.METRICS]
        if r.get("seeds", 1) > 1:
            out += [base | dict(metric=f"{m}_seed_sd", value=v)
                    for m, v in (r.get("seed_sd") or {}).items()]
    return out


def long_table(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Every value of every table, one per row, in LONG_COLUMNS."""
    results = _result_metrics()
    rows = _long(tables["table2"], "table2", results + _COST_METRICS[:2], True)
    rows += _long(tables["table4"], "table4", results, True)
    rows += _long(tables["table4"], "table4_costs", _COST_METRICS, False)
    rows += _long(tables["table5"], "table5", results, True)
    for r in tables["comparisons"].to_dict("records"):
        base = dict(table="comparisons", method=f"{r['method_a']} vs {r['method_b']}",
                    fold=r["task"], env=r["env"], profile=r["profile"], policy_seed=None)
        rows += [base | dict(metric=m, value=r[m]) for m in _CMP_METRICS]
    rows += _long_orderings(tables.get("orderings", pd.DataFrame()))
    out = pd.DataFrame(rows, columns=list(LONG_COLUMNS))
    out["policy_seed"] = out["policy_seed"].astype("Int64")
    for c in ("value", "ci_low", "ci_high", "paper"):
        out[c] = pd.to_numeric(out[c].map(lambda v: math.nan if v is None else v))
    return out


def _long_orderings(df: pd.DataFrame) -> list[dict]:
    """Orderings rows: per (profile, ordering, task) the number of seeds, whether it holds on
    every seed and on the mean, the paper's two rates; per seed the two success counts, the
    trials and whether it holds."""
    out = []
    for r in df.to_dict("records"):
        base = dict(table="orderings", method=r["ordering"], fold=r["task"], env=SIM_ENV,
                    profile=r["profile"], policy_seed=None)
        out.append(base | dict(metric="seeds", value=len(r["seeds"])))
        out += [base | dict(metric=m, value=_number(r[m])) for m in _ORDER_METRICS]
        for i, s in enumerate(r["seeds"]):
            out += [base | dict(policy_seed=int(s), metric=m, value=_number(r[m][i]))
                    for m in _ORDER_SEED_METRICS]
    return out


def _number(v: object) -> float | None:
    return None if v is None else float(v)


# --- whole documents -------------------------------------------------------------------------
def json_document(tables: dict[str, pd.DataFrame], notes: Sequence[str] = ()) -> dict:
    """Every numeric row of every table, the comparisons, the profiles seen and the warnings."""
    profiles = sorted(set(tables["table2"]["profile"])) if not tables["table2"].empty else []
    doc = {"profiles": profiles, "warnings": list(notes)}
    doc |= {n: records(tables[n]) for n in ("table2", "table4", "table5", "comparisons", "orderings")
            if n in tables}
    return doc


def document(tables: dict[str, pd.DataFrame], fmt: str, notes: Sequence[str] = (),
             parts: Sequence[str] | None = None) -> str:
    """Everything as one text in ``fmt`` (what tables.py prints on stdout); ``parts``: the
    latex columns (``analysis.latex.PARTS``; None: its default)."""
    if fmt == "json":
        return json.dumps(json_document(tables, notes), allow_nan=False, indent=1) + "\n"
    if fmt == "csv":
        return long_table(tables).to_csv(index=False)
    if fmt == "latex":
        from analysis import latex  # it imports this module
        return latex.document(tables, notes, parts or latex.DEFAULT_PARTS)
    head = "".join(f"> warning: {n}\n\n" for n in notes)
    parts = [f"# {TITLES[n]}\n{render(shown_frame(tables, n), fmt)}\n" for n in SHOWN
             if n not in OPTIONAL or not tables.get(n, pd.DataFrame()).empty]
    return head + "".join(parts)


def write_files(tables: dict[str, pd.DataFrame], fmt: str, out: Path, text: str,
                parts: Sequence[str] | None = None) -> list[Path]:
    """tables.<ext> (``text``) and, except for csv, one file per table, into ``out``."""
    if fmt == "latex":
        from analysis import latex
        return latex.write_files(tables, out, text, parts or latex.DEFAULT_PARTS)
    paths = [out / f"tables.{EXT[fmt]}"]
    atomic.write_text(paths[0], text)
    if fmt == "csv":
        return paths
    for n in SHOWN:
        if (n in OPTIONAL and tables.get(n, pd.DataFrame()).empty) or \
                (fmt == "json" and n == "table4_costs"):
            continue  # json: table4.json already holds the cost columns
        path = out / f"{n}.{EXT[fmt]}"
        if fmt == "json":
            body = json.dumps(records(tables[n]), allow_nan=False, indent=1) + "\n"
        else:
            body = render(shown_frame(tables, n), fmt)
        atomic.write_text(path, body)
        paths.append(path)
    return paths
