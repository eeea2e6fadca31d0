"""Tables 2, 4 and 5 (and Figure 6) from per-trial records, next to the paper's values.

    python analysis/tables.py [RUNS_DIR ...] [--trials FILE] [--format markdown|latex|csv|json]
                              [--out DIR] [--topple-scoring original|project] [--compare A,B ...]
                              [--columns count,rate,interval,paper,diff,sd] [--waterfall FILE|none]
                              [--scenes test|replication|other|pooled]

RUNS_DIR defaults to runs/latest if it exists, else runs/. Table 2: per task x method x env;
Table 4: per method x env, averaged over tasks, split into results and costs; Table 5: SSR-CCD
on every env other than "sim" ("sim-to-real proxy" for "shifted", "real" otherwise). Every
table is also keyed by profile. With several policy seeds (training runs) each value is the mean
over seeds and the intervals resample seeds and then trials (rules in analysis/summary.py).
Paper values are attached to sim rows (Tables 2, 4) and non-sim rows (Table 5); diff = ours -
paper; comparing a profile other than "paper" with them prints a warning.

Paired exact tests on success (:func:`paired_comparisons`), per task and pooled, on trials
matched by (profile, task, env, policy_seed, trial); trials without a partner are left out of
them, with a warning. The family tested (:func:`comparison_family`): the project's pairs
(:data:`COMPARISONS`: ssr_ccd vs ssr_l2cd and vs transporter, ssr_ccd_ft vs ssr_ccd) whose two
methods have trials, then every method that is not built in (:data:`BUILTIN_METHODS`: one fed in
with --trials or found in the runs folder) as method A against each baseline with trials
(:data:`BASELINES`: ssr_ccd, ssr_l2cd, transporter, spot_q). ``--compare A,B`` (repeatable)
tests exactly those pairs instead; a name without trials is a one-line error (exit 2) listing
the methods that have some. The p-values are Holm-adjusted over every row of the family tested.

Progress is scored by the original's test statistics (--topple-scoring original, the default:
the maximum reading after the trial's actions; an unstack trial of one action scores 1 and a
failed unstack trial that read 4 its second-to-last reading) or by the earlier rule
(--topple-scoring project: a topple keeps the progress before the toppling action); the records
keep the raw values (analysis/loading.py, docs/original_protocol.md).

Output goes to stdout only; --out DIR also writes the tables there (one file per table, and all
of them in tables.<ext>; csv: one tidy long table), figure6.png and profiles.png (and each figure
as PDF), and waterfall.md / waterfall.png (analysis/waterfall.py: the paper's success to ours,
one measured switch at a time) when the tables hold a method of the waterfall's manifest on its
profile (--waterfall: another manifest, or none; default results/switches/waterfall.yaml).
--format latex writes paper-ready tables (analysis/latex.py); --columns chooses which parts of
each metric they show.

Scene sets (``analysis.loading.SCENE_SETS``: test = trials 0-49, replication = 50-99, other = the
rest): rows of one set give the tables above, unchanged. Rows of several give each table on each
set and pooled, with a ``scenes`` column (markdown: "Scenes"), and a table of the sets on which
each of the paper's orderings holds (:func:`build_by_scenes`); latex then needs --scenes, which
also picks one set (or pooled: every trial as one set) for any format. The figures and the
waterfall show the pooled Table 4.
"""
from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path
from typing import Callable, Iterable, Sequence

import pandas as pd

from analysis import latex, metrics, orderings, paper, render, scene_sets, summary, waterfall
from analysis.loading import (
    DEFAULT_SCORING,
    POOLED_SCENES,
    UNKNOWN_PROFILE,
    AnalysisWarning,
    TrialDataError,
    default_runs_dir,
    load_trials,
    scene_set_names,
    scene_sets_present,
    validate_trials,
    warn,
)
from analysis.scene_sets import (
    has_scene_sets,
    pick_scenes,
    pooled,
    scene_document,
    write_scene_files,
)
from ssr.core.config import TASKS

METHOD_ORDER = paper.METHOD_ORDER
TASK_ORDER = ("stack", "unstack", "row", "vertical_square", "average")
ENV_ORDER = ("sim", "shifted", "real")
PROFILE_ORDER = ("paper", "cpu", "smoke")
COMPARISONS = (("ssr_ccd", "ssr_l2cd"), ("ssr_ccd", "transporter"), ("ssr_ccd_ft", "ssr_ccd"))
# The project's own methods; any other method gets paired tests against each of BASELINES.
BUILTIN_METHODS = frozenset(METHOD_ORDER) | {"ssr_ccd", "ssr_l2cd", "ssr_ccd_ft", "ssr_l2cd_ft",
                                             "spot_q", "transporter", "oracle", "random"}
BASELINES = ("ssr_ccd", "ssr_l2cd", "transporter", "spot_q")
PAIR_KEY = ["profile", "task", "env", "policy_seed", "trial"]
SIM = "sim"
SWEEP_HINT = "python -m ssr.sweep method=ssr_ccd fold=all"


def _rank(values: pd.Series, order: Sequence[str]) -> pd.Series:
    """Sort key: known names in paper order, then the rest alphabetically."""
    return values.map(lambda v: f"{order.index(v) if v in order else len(order):03d}{v}")


def _sorted(df: pd.DataFrame, cols: Sequence[str]) -> pd.DataFrame:
    keys = {"method": METHOD_ORDER, "task": TASK_ORDER, "env": ENV_ORDER,
            "profile": PROFILE_ORDER}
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
    """Per (profile, method, task, env) Table 2 values; paper values on sim rows."""
    rows = []
    for r in summary.summarize_trials(trials).to_dict("records"):
        ref = paper.table2_values(r["method"], r["task"]) if r["env"] == SIM \
            else dict.fromkeys(paper.TABLE2_KEYS)
        rows.append(_with_paper(dict(r, method_label=paper.METHOD_LABELS.get(r["method"])), ref))
    return _sorted(pd.DataFrame(rows), ["profile", "env", "task", "method"])


def _average_row(rows: pd.DataFrame) -> dict:
    avg = summary.average_over_tasks(rows)
    return dict(avg, **summary.efficiency_columns(avg["success_rate"], avg["progress"],
                                                  avg["train_steps"], avg["annotated_actions"]))


def build_table4(trials: pd.DataFrame) -> pd.DataFrame:
    """Per (profile, method, env): averages over tasks, costs and efficiency columns."""
    trials, rows = validate_trials(trials), []
    for (pr, m, e), own in trials.groupby(["profile", "method", "env"], sort=False):
        row = dict(profile=pr, method=m, method_label=paper.METHOD_LABELS.get(m), env=e,
                   **_average_row(own))
        ref = paper.table4_values(m) if e == SIM else dict.fromkeys(paper.TABLE4_KEYS)
        rows.append(_with_paper(row, ref))
    return _sorted(pd.DataFrame(rows), ["profile", "env", "method"]) if rows else pd.DataFrame()


def setting_label(env: str) -> str:
    """Table 5's label for an env: the "shifted" env is only a proxy for a real cell."""
    return "sim-to-real proxy" if env == "shifted" else "real"


def build_table5(trials: pd.DataFrame, table2: pd.DataFrame | None = None) -> pd.DataFrame:
    """SSR-CCD per task and averaged, on every env other than sim, next to Table 5."""
    trials = validate_trials(trials)
    t2 = build_table2(trials) if table2 is None else table2
    rows = []
    off = t2[(t2["method"] == "ssr_ccd") & (t2["env"] != SIM)]
    for (pr, e), cells in off.groupby(["profile", "env"], sort=False):
        for r in cells.to_dict("records"):
            rows.append(_with_paper(dict(r, setting=setting_label(e)),
                                    paper.table5_values(r["task"])))
        own = trials[(trials["method"] == "ssr_ccd") & (trials["env"] == e)
                     & (trials["profile"] == pr)]
        avg = dict(profile=pr, method="ssr_ccd", method_label=paper.METHOD_LABELS["ssr_ccd"],
                   task="average", env=e, setting=setting_label(e),
                   **summary.average_over_tasks(own))
        avg.pop("tasks")
        rows.append(_with_paper(avg, paper.table5_values("average")))
    cols = list(t2.columns) + ["setting"]
    return _sorted(pd.DataFrame(rows, columns=cols), ["profile", "env", "task"])


def comparison_family(methods: Iterable[str]) -> list[tuple[str, str]]:
    """The default (method_a, method_b) pairs among ``methods`` (those with trials): each of
    COMPARISONS whose two methods are present, then every method not in BUILTIN_METHODS (by
    name) against each present one of BASELINES, in that order."""
    present = set(methods)
    family = [(a, b) for a, b in COMPARISONS if a in present and b in present]
    return family + [(m, b) for m in sorted(present - BUILTIN_METHODS) for b in BASELINES
                     if b in present]


def parse_compare(specs: Sequence[str], methods: Iterable[str]
                  ) -> tuple[list[tuple[str, str]], str | None]:
    """``--compare A,B`` values -> (the pairs in the order given, repeats dropped; None), or
    ([], a one-line reason) when one is not two different methods that have trials."""
    present = set(methods)
    listed = ", ".join(sorted(present, key=lambda v: _rank(pd.Series([v]), METHOD_ORDER)[0]))
    pairs: list[tuple[str, str]] = []
    for spec in specs:
        names = [n.strip() for n in spec.split(",")]
        if len(names) != 2 or not all(names) or names[0] == names[1]:
            return [], f"--compare {spec!r}: give two different methods as A,B; methods with trials: {listed}"
        for n in names:
            if n not in present:
                why = "has no trials" if n in BUILTIN_METHODS else "is an unknown method"
                return [], f"--compare {spec}: {n} {why}; methods with trials: {listed}"
        if (names[0], names[1]) not in pairs:
            pairs.append((names[0], names[1]))
    return pairs, None


def paired_comparisons(trials: pd.DataFrame, family: Sequence[tuple[str, str]] | None = None,
                       scenes: str | None = None) -> pd.DataFrame:
    """Paired exact tests of each (method_a, method_b) of ``family`` (default
    :func:`comparison_family` of the methods with trials), per (profile, env, task) and pooled
    ("all"), Holm-adjusted over all rows; pairs are trials with the same (profile, task, env,
    policy_seed, trial). One row per (pair, profile, env, task).

    b10: pairs where method_a succeeded and method_b failed; b01 the reverse. p is the exact
    sign-flip test with the scene (task, trial) as the unit (``metrics.clustered_sign_test``):
    the pairs of several policy seeds on one scene are not independent. With one seed this is
    the exact McNemar test. ``scenes``: the scene set the rows are, named in the warnings.
    """
    trials, rows = validate_trials(trials), []
    say = (lambda msg: warn(f"{scenes} scenes: {msg}")) if scenes else warn
    if family is None:
        family = comparison_family(trials["method"].unique())
    for a, b in family:
        A, B = (trials[trials["method"] == m][PAIR_KEY + ["success", "seed"]] for m in (a, b))
        if A.empty or B.empty:
            continue
        if A.duplicated(PAIR_KEY).any() or B.duplicated(PAIR_KEY).any():
            say(f"cannot pair {a} with {b}: several rows share a {tuple(PAIR_KEY)} (two folds "
                "with one task?)")
            continue
        pairs = A.merge(B, on=PAIR_KEY, suffixes=("_a", "_b"))
        if pairs.empty:
            say(f"{a} vs {b}: no trials share a {tuple(PAIR_KEY)}, so there is nothing to pair "
                f"(profiles {sorted(set(A['profile']))} vs {sorted(set(B['profile']))}, envs "
                f"{sorted(set(A['env']))} vs {sorted(set(B['env']))})")
            continue
        _warn_unpaired(a, b, A, B, pairs, say)
        if (pairs["seed_a"] != pairs["seed_b"]).any():
            say(f"{a} vs {b}: {int((pairs['seed_a'] != pairs['seed_b']).sum())} matched trials "
                "have different scene seeds (not the same scenes)")
        groups = [(pr, e, t, g) for (pr, e, t), g in pairs.groupby(["profile", "env", "task"],
                                                                    sort=False)]
        groups += [(pr, e, "all", g) for (pr, e), g in pairs.groupby(["profile", "env"],
                                                                     sort=False)]
        for pr, e, t, g in groups:
            a_only = g["success_a"].astype(int) - g["success_b"].astype(int)  # +1, 0 or -1
            b10, b01 = int((a_only == 1).sum()), int((a_only == -1).sum())
            p = metrics.clustered_sign_test(a_only.groupby([g["task"], g["trial"]]).sum()
                                            .to_numpy(int))
            rows.append(dict(method_a=a, method_b=b, profile=pr, env=e, task=t, pairs=len(g),
                             seeds=int(g["policy_seed"].nunique()),
                             success_a=int(g["success_a"].sum()),
                             success_b=int(g["success_b"].sum()), b01=b01, b10=b10, p=p))
    out = pd.DataFrame(rows)
    if not out.empty:
        out["p_holm"] = metrics.holm(out["p"].to_numpy())
    return out


def _warn_unpaired(a: str, b: str, A: pd.DataFrame, B: pd.DataFrame, pairs: pd.DataFrame,
                   say: Callable[[str], None] = warn) -> None:
    """One warning when trials of a (profile, env) that both methods ran have no partner (other
    policy seeds or trial ranges): the paired test leaves them out, unlike Tables 2 and 4."""
    shared = A[["profile", "env"]].drop_duplicates().merge(B[["profile", "env"]].drop_duplicates())
    n_a, n_b = (len(X.merge(shared)) for X in (A, B))
    if len(pairs) < max(n_a, n_b):
        say(f"{a} vs {b}: {n_a - len(pairs)} of {n_a} {a} trials and {n_b - len(pairs)} of {n_b} {b} "
            f"trials have no partner with the same {tuple(PAIR_KEY)} and are left out of the paired "
            "test (different policy seeds or trial ranges)")


def coverage_warning(trials: pd.DataFrame) -> str | None:
    """A note when Table 4 averages fewer than the paper's four tasks for some method (sim env):
    such an average cannot be compared with the paper's."""
    sim = trials[trials["env"] == SIM]
    if sim.empty:
        return None
    tasks = sim.groupby("method")["task"].nunique()
    short = tasks[tasks < len(TASKS)]
    if short.empty:
        return None
    shown = ", ".join(f"{m} ({int(n)})" for m, n in short.items())
    return (f"Table 4 averages fewer than {len(TASKS)} tasks for {shown}; those averages cannot be "
            "compared with the paper's four-task average (run fold=all)")


def profile_warning(tables: dict[str, pd.DataFrame]) -> str | None:
    """One line when rows of a recorded profile other than "paper" sit next to paper values."""
    names = set()
    for n in ("table2", "table4", "table5"):
        df = tables[n]
        if df.empty or "paper_success_rate" not in df:
            continue
        has_ref = df["paper_success_rate"].map(_finite)
        names |= set(df.loc[has_ref, "profile"]) - {"paper", UNKNOWN_PROFILE}
    if not names:
        return None
    shown = ", ".join(sorted(names, key=lambda v: _rank(pd.Series([v]), PROFILE_ORDER)[0]))
    return (f"profile {shown} is compared with the paper's values, which were measured with the "
            "paper's settings (profile=paper): the differences include that profile's scale-down")


def build_all(trials: pd.DataFrame, family: Sequence[tuple[str, str]] | None = None,
              scenes: str | None = None) -> dict[str, pd.DataFrame]:
    """All tables, the paired comparisons of ``family`` (None: the default family) and the
    paper's orderings, from per-trial rows (``scenes``: their scene set, named in warnings)."""
    trials = validate_trials(trials)
    t2 = build_table2(trials)
    return {"table2": t2, "table4": build_table4(trials), "table5": build_table5(trials, t2),
            "comparisons": paired_comparisons(trials, family, scenes),
            "orderings": orderings.build_orderings(trials)}


def build_by_scenes(trials: pd.DataFrame, family: Sequence[tuple[str, str]] | None = None
                    ) -> dict[str, pd.DataFrame]:
    """:func:`build_all` on each scene set and pooled (``analysis.scene_sets.build_by_scenes``)."""
    return scene_sets.build_by_scenes(validate_trials(trials), build_all, family)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dirs", nargs="*", type=Path, help="sweep directories")
    ap.add_argument("--trials", action="append", default=[], type=Path,
                    help="external per-trial table (.csv or .parquet); repeatable")
    ap.add_argument("--format", choices=list(render.EXT), default="markdown")
    ap.add_argument("--out", type=Path, help="write the table files, figure6 and profiles (.png "
                    "and .pdf) into this folder (nothing is written without it)")
    ap.add_argument("--topple-scoring", choices=list(metrics.PROGRESS_SCORING), default=DEFAULT_SCORING,
                    help="how a trial's progress is scored: original (the original's test statistics: "
                    "unstack topples and immediate ends special-cased) or project (a topple keeps the "
                    "progress before the toppling action); default %(default)s")
    ap.add_argument("--compare", action="append", default=[], metavar="A,B",
                    help="paired test of method A vs method B instead of the default family; "
                    "repeatable (Holm-adjusted over the pairs given)")
    ap.add_argument("--columns", metavar="PARTS", help="--format latex: the parts of each metric "
                    f"shown, comma-separated, of {','.join(latex.PARTS)} (default "
                    f"{','.join(latex.DEFAULT_PARTS)})")
    ap.add_argument("--waterfall", metavar="FILE", help="with --out: the manifest of waterfall.md "
                    "and .png (default: this repository's results/switches/waterfall.yaml when "
                    "present); none: write no waterfall")
    ap.add_argument("--scenes", choices=[*scene_set_names(), POOLED_SCENES], help="the tables of "
                    "one scene set only (test: trials 0-49, replication: 50-99, other: the rest; "
                    "pooled: all trials as one set). Default: each set present and pooled, when "
                    "the runs hold more than one")
    return ap.parse_args(argv)


def waterfall_manifest(arg: str | None) -> tuple[Path | None, str | None]:
    """(the manifest to draw, None), (None, None) for none, or (None, a one-line reason)."""
    if arg == "none":
        return None, None
    path = waterfall.MANIFEST if arg is None else Path(arg)
    if not path.is_file():
        return None, (None if arg is None else f"--waterfall {arg}: no such file; give a manifest "
                      f"such as {waterfall.MANIFEST}, or none")
    try:
        waterfall.load_manifest(path)
    except waterfall.ManifestError as e:
        return None, f"--waterfall: {e}"
    return path, None


def output_dir_error(out: Path) -> str | None:
    """Why ``out`` cannot take output files (None when it can: created if missing)."""
    if out.exists() and not out.is_dir():
        return f"--out {out} is a file, not a folder; pass a folder (it is created if missing)"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--out {out}: cannot create the folder ({e.strerror or e}); pick a writable one"
    probe = out / ".write-test"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        return f"--out {out}: the folder is not writable ({e.strerror or e}); pick a writable one"
    return None


def load_or_explain(dirs: list[Path], trials_files: list[Path], topple_scoring: str | None = None
                    ) -> tuple[pd.DataFrame | None, int]:
    """(trial rows, 0), or (None, exit code) after one line on stderr."""
    try:
        trials = load_trials(dirs, trials_files, topple_scoring=topple_scoring)
    except (TrialDataError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return None, 1
    if trials.empty:
        looked = ", ".join(str(p.resolve()) for p in dirs + trials_files)
        print(f"error: no trial records found in {looked} (looked for index.jsonl and "
              f"trial_*.mcap). Produce runs with: {SWEEP_HINT}", file=sys.stderr)
        return None, 2
    return trials, 0


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(argv)
    dirs = list(args.runs_dirs) or ([] if args.trials else [default_runs_dir()])
    if args.out is not None and (msg := output_dir_error(args.out)):
        return _error(msg)
    parts = latex.DEFAULT_PARTS
    if args.columns is not None:
        if args.format != "latex":
            return _error(f"--columns chooses the columns of --format latex, not {args.format}")
        parts, msg = latex.parse_parts(args.columns)
        if msg:
            return _error(msg)
    manifest, msg = waterfall_manifest(args.waterfall)
    if msg:
        return _error(msg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnalysisWarning)  # warn() already wrote them to stderr
        trials, rc = load_or_explain(dirs, args.trials, args.topple_scoring)
        if trials is None:
            return rc
        if args.scenes is not None:
            trials, msg = pick_scenes(trials, args.scenes)
            if msg:
                return _error(msg)
        elif args.format == "latex" and len(held := scene_sets_present(trials)) > 1:
            return _error(f"--format latex lays out one scene set and these runs hold {' and '.join(held)}: "
                          f"add --scenes {', '.join(held)} or {POOLED_SCENES}")
        family, msg = parse_compare(args.compare, trials["method"].unique())
        if msg:
            return _error(msg)
        tables = build_all(trials, family or None) if args.scenes == POOLED_SCENES \
            else build_by_scenes(trials, family or None)
        note = profile_warning(tables)
        if note:
            warn(note)
        coverage = coverage_warning(trials)
        if coverage:
            warn(coverage)
        if args.format == "latex":
            for msg in latex.width_warnings(tables, parts):
                warn(msg)
    notes = [n for n in (note, coverage) if n]
    several = has_scene_sets(tables)
    text = scene_document(tables, args.format, notes) if several \
        else render.document(tables, args.format, notes, parts)
    print(text, end="")
    if args.out is not None:
        written = write_scene_files(tables, args.format, args.out, text) if several \
            else render.write_files(tables, args.format, args.out, text, parts)
        from analysis.figure import write_figures
        table4 = pooled(tables["table4"])  # the figures and the waterfall show every scene
        written += write_figures(table4, summary.run_scores(trials), args.out)
        if manifest is not None:
            written += waterfall.write_waterfall(table4, args.out, manifest)
        for path in written:
            print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
