r"""Paper-ready LaTeX of the tables (``tables.py --format latex``): one ``table`` environment per
table, with a ``\caption`` and a ``\label`` (``tab:table2``, ...), sized for the text width of a
plain ``\documentclass{article}`` (:data:`TEXT_WIDTH_PT`); only booktabs is needed.

Each metric of Tables 2, 4 and 5 (``analysis.metrics.METRICS``, then the tie rate) is a group of
columns, one per *part* (:data:`PARTS`, chosen with ``--columns``; default
:data:`DEFAULT_PARTS`): count (the "k/n" of the metric's cell template), rate (ours), interval
(its 95 % interval, or +- SE), paper (the paper's value), diff (ours - paper) and sd (the
across-seed SD of success, beside Seeds). Rates are in percent. Table 4's costs put the paper's
values (and the differences) in a row under each method's; the orderings show the paper's rates
with the paper part. Rows sit under a header row per task (Table 2), comparison or ordering, and
per env and profile where those vary; a column that is the same in every row (env, profile,
setting, tasks, seeds) is left out and named in the caption, and a column with no value in any
row is left out. Every cell is escaped and every non-ASCII symbol spelled as a LaTeX macro
(``analysis.render._TEX``).

:func:`width_pt` estimates a table's natural width from Computer Modern metrics (matplotlib's
cmr10, scaled to cmr8 for ``\footnotesize``; kerning ignored); tables.py warns when a choice of
parts makes a table wider than the text.
"""
from __future__ import annotations

import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import pandas as pd

from analysis import metrics, render
from analysis.render import _f, _finite
from ssr.core import files as atomic

PARTS = ("count", "rate", "interval", "paper", "diff", "sd")
DEFAULT_PARTS = ("count", "rate", "paper")
TEXT_WIDTH_PT = 345.0  # \textwidth of \documentclass{article} (10 pt, letter or A4 paper)
FONT = r"\footnotesize"
FONT_PT, FONT_SCALE = 8.0, 1.0625  # cmr8 is 1.0625 times as wide per em as cmr10 (its digits)
TABCOLSEP_PT = 3.0
NONE = "–"  # a cell without a value
CAPTIONS = {
    "table2": "Per-task test metrics (the paper's Table~2 is its Sec.~C.3 text).",
    "table4": "Averages over tasks (the paper's Table~4, results): means of the per-task "
              "values; one seed: Wilson interval at $n$ = all trials, progress SE = "
              r"$\sqrt{\sum_t SE_t^2}/T$; several seeds: crossed seed $\times$ scene bootstrap.",
    "table4_costs": "Training and annotation costs (the paper's Table~4, costs): means over "
                    "trials; $S$: success rate, $P$: progress, $T$: train steps, $A$: "
                    "annotated actions.",
    "table5": "SSR-CCD off the nominal sim (the paper's Table~5: real robot; the shifted env "
              "is a sim-to-real proxy).",
    "comparisons": r"Paired exact tests on success: $k_A$, $k_B$ successes on the pairs, "
                   r"$b_{10}$ pairs only A solved, $b_{01}$ only B; $p$: exact McNemar (several "
                   r"seeds: sign-flip test by scene), Holm-adjusted over all {n} tests.",
    "orderings": r"The paper's orderings between methods, per policy seed (sim success on the "
                 r"same scenes): successes of A:B per seed, $^\dagger$ where it fails; $n$ "
                 "trials per seed.",
}
_SHORT = {"action_efficiency": "Eff."}  # a metric's group header where its label is too wide
_PART_NOTES = {"count": "$k/n$ counts", "rate": "ours (\\%)", "interval": "95\\% interval "
               "($\\pm$ SE for progress)", "paper": "the paper's value", "diff": "$\\Delta$ = ours "
               "$-$ paper", "sd": "SD of success over seeds"}


@dataclass(frozen=True)
class Column:
    """One tabular column: ``head`` and ``group`` (spanning header) are TeX; ``cell(row)`` is a
    row's plain text (escaped when written). ``constant``: the caption's name for it when every
    row has the same value and it is left out ("": always kept)."""
    head: str
    cell: Callable[[dict], str]
    group: str = ""
    align: str = "r"
    constant: str = ""


@dataclass(frozen=True)
class Layout:
    """A table ready to write: ``columns``, ``rows`` (a list of cells per row, or a str: a group
    header row), the caption (TeX) and the label."""
    columns: list[Column]
    rows: list[list[str] | str]
    caption: str
    label: str


def escape(text: str) -> str:
    """Plain text -> TeX: specials escaped, non-ASCII symbols as macros; raises on others."""
    out = re.sub(r"([&%$#_{}])", r"\\\1", str(text).replace("\\", "\0"))
    out = out.replace("\0", r"\textbackslash{}").replace("~", r"\textasciitilde{}")
    out = out.replace("^", r"\textasciicircum{}")
    for k, v in ((">=", r"$\geq$"), ("<=", r"$\leq$"), (">", r"\textgreater{}"),
                 ("<", r"\textless{}"), ("|", r"\textbar{}")):
        out = out.replace(k, v)
    for k, v in render._TEX.items():
        out = out.replace(k, v)
    if odd := sorted({c for c in out if ord(c) > 127}):
        raise ValueError(f"no LaTeX spelling for {odd}; add them to analysis.render._TEX")
    return out


def parse_parts(text: str) -> tuple[tuple[str, ...], str | None]:
    """``--columns`` text -> (the parts in PARTS order, None) or ((), the one-line reason)."""
    got = {p.strip() for p in text.split(",") if p.strip()}
    if not got or got - set(PARTS):
        bad = ", ".join(sorted(got - set(PARTS))) or "nothing"
        return (), f"--columns {text!r}: {bad} is not a part; choose from {','.join(PARTS)}"
    return tuple(p for p in PARTS if p in got), None


# --- columns of each table -------------------------------------------------------------------
def _num(v: object, spec: str = ".2f", sign: bool = False) -> str:
    """A number as text (a leading minus as "−"; "+" before the others with ``sign``)."""
    if not _finite(v):
        return NONE
    text = _f(v, spec)
    return "−" + text[1:] if text.startswith("-") else ("+" if sign else "") + text


def _pct(v: object, sign: bool = False, digits: int = 0) -> str:
    """A fraction as a percentage without the sign ("47"); NONE when undefined."""
    return _num(100 * float(v), f".{digits}f", sign) if _finite(v) else NONE


def _text(key: str, head: str, constant: str = "") -> Column:
    return Column(head, lambda r: str(r.get(key)), align="l", constant=constant)


def _metric_columns(m: metrics.Metric, parts: Sequence[str], df: pd.DataFrame) -> list[Column]:
    group, cols = escape(_SHORT.get(m.name, m.label)), []
    off = lambda r: r.get("task") in m.not_for  # noqa: E731
    count = re.search(r"\{(\w+)\}/\{(\w+)\}", m.shown)
    if "count" in parts and count:
        k, n = count.groups()
        cols.append(Column("$k/n$", lambda r: NONE if off(r) or not _finite(r.get(n)) else
                           f"{int(r[k])}/{int(r[n])}", group))
    if "rate" in parts:
        cols.append(Column("\\%", lambda r: NONE if off(r) else _pct(r.get(m.name)), group))
    if "interval" in parts and (m.ci_columns or m.se):
        def interval(r: dict) -> str:
            if off(r):
                return NONE
            if m.se:
                return f"± {_pct(r[m.se], digits=1)}" if _finite(r.get(m.se)) else NONE
            lo, hi = (r.get(c) for c in m.ci_columns)
            return f"[{_pct(lo)}, {_pct(hi)}]" if _finite(lo) and _finite(hi) else NONE
        cols.append(Column("95\\% CI" if m.ci_columns else "SE", interval, group))
    if "paper" in parts and f"paper_{m.name}" in df:
        def ref(r: dict) -> str:
            p, se = r.get(f"paper_{m.name}"), r.get(f"paper_{m.se}") if m.se else None
            tail = f" ± {_pct(se, digits=1)}" if "interval" in parts and _finite(se) else ""
            return _pct(p) + tail if _finite(p) else NONE
        cols.append(Column("paper", ref, group))
    if "diff" in parts and f"diff_{m.name}" in df:
        cols.append(Column("$\\Delta$", lambda r: _pct(r.get(f"diff_{m.name}"), sign=True), group))
    return cols


def _result_columns(df: pd.DataFrame, parts: Sequence[str]) -> list[Column]:
    cols = [Column("Seeds", lambda r: str(r["seeds"]), constant="seeds")]
    if "sd" in parts:
        cols.append(Column("SD", lambda r: _num((r.get("seed_sd") or {}).get("success_rate"))))
    for m in metrics.METRICS.values():
        cols += _metric_columns(m, parts, df)
    return cols + [Column("Ties", lambda r: _pct(r.get("tie_rate")))]


_COSTS = (("train_steps", "Train steps", ",.0f"), ("annotated_actions", "Ann.\\ actions", ",.0f"),
          ("success_per_train_step", "$S/(T{+}1)$", ".2g"),
          ("progress_per_train_step", "$P/(T{+}1)$", ".2g"),
          ("success_per_annotated_action", "$S/A$", ".2g"),
          ("progress_per_annotated_action", "$P/A$", ".2g"))


def _cost_columns() -> list[Column]:
    return [Column(head, lambda r, k=k, spec=spec: _num(r.get(k), spec, r["_part"] == "diff"))
            for k, head, spec in _COSTS]


def _cost_records(df: pd.DataFrame, parts: Sequence[str]) -> list[dict]:
    """Table 4's rows, each followed by a row of the paper's values ("paper") and of the
    differences ("diff") where it has any, as chosen by ``parts``."""
    out = []
    for r in df.to_dict("records"):
        if "rate" in parts:
            out.append(dict(r, _part="rate"))
        for part in ("paper", "diff"):
            values = {k: r.get(f"{part}_{k}") for k, _, _ in _COSTS}
            if part in parts and any(_finite(v) for v in values.values()):
                label = part if "rate" in parts else f"{r['method']} ({part})"
                out.append(dict(r, **values, method=label, _part=part))
    return out


def _comparison_columns() -> list[Column]:
    return [_text("task", "Task"), Column("Pairs", lambda r: str(r["pairs"])),
            Column("Seeds", lambda r: str(r["seeds"]), constant="seeds"),
            Column("$k_A$", lambda r: str(r["success_a"])),
            Column("$k_B$", lambda r: str(r["success_b"])),
            Column("$b_{10}$", lambda r: str(r["b10"])), Column("$b_{01}$", lambda r: str(r["b01"])),
            Column("$p$", lambda r: f"{r['p']:.3g}"),
            Column("$p_{\\mathrm{Holm}}$", lambda r: f"{r['p_holm']:.3g}")]


def _per_seed(r: dict) -> str:
    return ", ".join(f"{a}:{b}" + ("" if h else "†") for a, b, h in
                     zip(r["successes_a"], r["successes_b"], r["holds"]))


def _ordering_columns(parts: Sequence[str]) -> list[Column]:
    yes = lambda v: "yes" if v else "no"  # noqa: E731
    cols = [_text("task", "Task"), Column("A:B per seed", _per_seed, align="l"),
            Column("$n$", lambda r: ", ".join(str(n) for n in dict.fromkeys(r["trials"]))),
            Column("every seed", lambda r: yes(r["holds_every_seed"]), "Holds"),
            Column("seed mean", lambda r: yes(r["holds_on_mean"]), "Holds")]
    if "paper" in parts:
        cols += [Column(h, lambda r, k=k: _pct(r[k]), "Paper") for h, k in (("A", "paper_a"),
                                                                             ("B", "paper_b"))]
    return cols


def _spec(name: str, df: pd.DataFrame, parts: Sequence[str]):
    """(columns, records, the title of a row's group header row or None)."""
    method = _text("method", "Method")
    if name == "table2":
        return [method] + _result_columns(df, parts), None, lambda r: r["task"]
    if name == "table4":
        return [method, _text("tasks", "Tasks", "tasks")] + _result_columns(df, parts), None, None
    if name == "table4_costs":
        return [method] + _cost_columns(), _cost_records(df, parts), None
    if name == "table5":
        return ([_text("task", "Task"), _text("setting", "Setting", "setting")]
                + _result_columns(df, parts), None, None)
    if name == "comparisons":
        return _comparison_columns(), None, lambda r: f"{r['method_a']} vs {r['method_b']}"
    return _ordering_columns(parts), None, lambda r: r["ordering"]


def layout(tables: dict[str, pd.DataFrame], name: str, parts: Sequence[str] = DEFAULT_PARTS
           ) -> Layout | None:
    """The layout of one of ``render.SHOWN``'s tables (None when it has no rows).

    Rows are grouped by env and profile (where they vary; else the caption names them) and by
    the table's own title (task, comparison or ordering), one header row per group."""
    df = tables.get("table4" if name == "table4_costs" else name)
    if df is None or df.empty:
        return None
    cols, records, title = _spec(name, df, parts)
    records = df.to_dict("records") if records is None else records
    context = [k for k in ("env", "profile") if k in df and df[k].nunique() > 1]
    fixed = [f"{k} {escape(df[k].iloc[0])}" for k in ("env", "profile")
             if k in df and k not in context]
    cells = [[c.cell(r) for c in cols] for r in records]
    keep = []
    for i, c in enumerate(cols):
        values = {row[i] for row in cells}
        if c.constant and len(values) == 1:
            fixed.append(f"{c.constant} {escape(values.pop())}")
        elif values != {NONE}:
            keep.append(i)
    rows: list[list[str] | str] = []
    last = None
    for r, row in zip(records, cells):
        where = ", ".join(str(r[k]) for k in context)
        head = f"{title(r)} ({where})" if title and where else (title(r) if title else where)
        if head and head != last:
            rows.append(head)
        last = head
        rows.append([row[i] for i in keep])
    return Layout([cols[i] for i in keep], rows, _caption(name, parts, fixed, len(df)),
                  f"tab:{name.replace('_', '-')}")


def _caption(name: str, parts: Sequence[str], fixed: list[str], n: int) -> str:
    text = CAPTIONS[name].replace("{n}", str(n))
    if name in ("table2", "table4", "table5"):
        text += (" Rates in \\%; per metric: " + ", ".join(_PART_NOTES[p] for p in parts
                                                        if p != "sd")
                 + f"; Eff.: action efficiency; Ties: tie rate; {escape(NONE)}: none.")
    elif name == "table4_costs" and (extra := [p for p in ("paper", "diff") if p in parts]):
        text += (f" Under a method: its {' and '.join(extra)} row{'s' * (len(extra) > 1)}"
                 + (" (diff: ours $-$ paper)" if "diff" in extra else "") + ".")
    return text + (f" All rows: {', '.join(fixed)}." if fixed else "")


# --- TeX and width ---------------------------------------------------------------------------
def _groups(cols: list[Column]) -> list[tuple[str, int, int]]:
    """(group, first, last) runs of consecutive columns, 0-based and inclusive."""
    out: list[tuple[str, int, int]] = []
    for i, c in enumerate(cols):
        if out and out[-1][0] == c.group and c.group:
            out[-1] = (c.group, out[-1][1], i)
        else:
            out.append((c.group, i, i))
    return out


def tex(lay: Layout) -> str:
    """The ``table`` environment of a layout."""
    cols, n = lay.columns, len(lay.columns)
    lines = [r"\begin{table}[htbp]", r"\centering", FONT, rf"\setlength{{\tabcolsep}}"
             rf"{{{TABCOLSEP_PT:g}pt}}", rf"\caption{{{lay.caption}}}", rf"\label{{{lay.label}}}",
             rf"\begin{{tabular}}{{{''.join(c.align for c in cols)}}}", r"\toprule"]
    groups = _groups(cols)
    if any(g for g, _, _ in groups):
        lines.append(" & ".join(rf"\multicolumn{{{b - a + 1}}}{{c}}{{{g}}}" if g and b > a else g
                                for g, a, b in groups) + r" \\")
        lines.append(" ".join(rf"\cmidrule(lr){{{a + 1}-{b + 1}}}" for g, a, b in groups if g))
    lines += [" & ".join(c.head for c in cols) + r" \\", r"\midrule"]
    for row in lay.rows:
        if isinstance(row, str):
            lines.append(rf"\multicolumn{{{n}}}{{l}}{{\textit{{{escape(row)}}}}} \\")
        else:
            lines.append(" & ".join(escape(c) for c in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


@functools.cache
def _advances() -> tuple[dict[int, float], float]:
    """cmr10's advance widths in em per code point, and the mean width for any other."""
    from matplotlib import ft2font, get_data_path
    font = ft2font.FT2Font(os.path.join(get_data_path(), "fonts", "ttf", "cmr10.ttf"))
    flag = getattr(getattr(ft2font, "LoadFlags", None), "NO_SCALE", None)
    flag = ft2font.LOAD_NO_SCALE if flag is None else flag
    widths = {c: font.load_char(c, flags=flag).horiAdvance / font.units_per_EM
              for c in range(32, 127)}
    return widths, sum(widths.values()) / len(widths)


# Widths (em) of what cmr10's glyphs do not give: LaTeX's \_ rule, symbols set from cmsy10.
_EM = {"_": 0.36, "±": 0.7778, "·": 0.2778, "–": 0.5, "—": 1.0, "†": 0.32, "Δ": 0.8333,
       "×": 0.7778, "−": 0.7778}


def text_pt(text: str) -> float:
    """The width of plain text in the table's font, in pt (an estimate: no kerning)."""
    widths, mean = _advances()
    em = sum(_EM.get(ch, widths.get(ord(ch), mean)) for ch in text)
    return em * FONT_PT * FONT_SCALE


def _plain(head: str) -> str:
    """A TeX header's visible text, roughly (for its width)."""
    text = re.sub(r"\\(mathrm|textit|sqrt)", "", head).replace(r"\ ", " ").replace(r"\%", "%")
    return re.sub(r"[${}^\\]", "", text.replace("{+}", "+").replace("_", ""))


def width_pt(lay: Layout) -> float:
    """Estimated natural width of the layout's tabular, in pt (cells, headers, spanning group
    headers and group rows; 2 x tabcolsep per column)."""
    sep = 2 * TABCOLSEP_PT
    w = [max([text_pt(_plain(c.head))] + [text_pt(r[i]) for r in lay.rows if not isinstance(r, str)])
         + sep for i, c in enumerate(lay.columns)]
    for g, a, b in _groups(lay.columns):
        if g:
            w[b] += max(0.0, text_pt(_plain(g)) + sep - sum(w[a:b + 1]))
    titles = [text_pt(r) + sep for r in lay.rows if isinstance(r, str)]
    return max([sum(w)] + titles)


# --- documents -------------------------------------------------------------------------------
def layouts(tables: dict[str, pd.DataFrame], parts: Sequence[str] = DEFAULT_PARTS
            ) -> dict[str, Layout | None]:
    """Every SHOWN table's layout (None: no rows), in order."""
    return {n: layout(tables, n, parts) for n in render.SHOWN}


def width_warnings(tables: dict[str, pd.DataFrame], parts: Sequence[str]) -> list[str]:
    """One line per table estimated wider than the text width."""
    out = []
    for n, lay in layouts(tables, parts).items():
        if lay is not None and (w := width_pt(lay)) > TEXT_WIDTH_PT:
            out.append(f"latex {n} is about {w:.0f} pt wide, more than the {TEXT_WIDTH_PT:.0f} pt "
                       f"text width of a plain article: show fewer parts with --columns (now "
                       f"{','.join(parts)})")
    return out


def _body(name: str, lay: Layout | None) -> str:
    return tex(lay) if lay is not None else f"% {render.TITLES[name]}: no rows\n"


def document(tables: dict[str, pd.DataFrame], notes: Sequence[str] = (),
             parts: Sequence[str] = DEFAULT_PARTS) -> str:
    """Every table, after a comment naming what the document needs and the warnings."""
    head = ("% Tables for \\documentclass{article} with \\usepackage{booktabs}: \\input this "
            "file, or each table's own file\n")
    head += "".join(f"% warning: {n}\n" for n in notes)
    return head + "".join(f"\n{_body(n, lay)}" for n, lay in layouts(tables, parts).items()
                          if lay is not None or n not in render.OPTIONAL)


def write_files(tables: dict[str, pd.DataFrame], out: Path, text: str,
                parts: Sequence[str] = DEFAULT_PARTS) -> list[Path]:
    """tables.tex (``text``) and one <table>.tex per table (comparisons and orderings only when
    they have rows) in ``out``; returns the paths."""
    paths = [out / "tables.tex"]
    atomic.write_text(paths[0], text)
    for n, lay in layouts(tables, parts).items():
        if lay is None and n in render.OPTIONAL:
            continue
        paths.append(out / f"{n}.tex")
        atomic.write_text(paths[-1], _body(n, lay))
    return paths
