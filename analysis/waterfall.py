"""The waterfall from the paper's success to ours, one measured difference at a time (issue 21).

    python analysis/waterfall.py [RUNS_DIR ...] [--trials FILE] [--manifest FILE] [--out DIR]

Also written by ``analysis/tables.py --out DIR`` (waterfall.md and waterfall.png) when the
tables hold a method of the manifest on its profile. It starts at the paper's Table 4 success of
a method and ends at ours (the tables' Table 4 value: the mean over tasks of the mean over policy
seeds). Each step is one setting where ours differs from the paper or the original code, listed
in the manifest (``results/switches/waterfall.yaml``: name, base and switch folders, which side
has the paper's setting) and measured by two seed-0 sweeps there that differ in that setting:

- bar = (successes with our setting - successes with the paper's) / pairs, in percentage points;
  so paper + every bar + the remainder = ours, and a positive bar is our setting raising success.
- interval: :func:`analysis.metrics.paired_difference_interval` (exact given the discordant
  pairs; it inverts the exact McNemar test printed beside it).
- noise floor: the manifest's null run of the step's base (the same sweep run again); its
  discordant pairs are shown beside the step's, or "not measured" while it is missing.
- perturbation floor: the manifest's perturbation runs of the step's base (a change that should
  move nothing systematically, e.g. the rotation mend): their discordant pairs and net effect
  stand beside each step's. A same-machine rerun moves nothing, but any perturbation reshuffles
  many outcomes, so a step's discordant count is read against these, and its McNemar p is what
  tells an effect from the reshuffle.
- a step whose folder is missing (or lacks the method's trials) is "not measured" and draws no
  bar; one the README quotes without a committed run is "quoted, run not committed" (no bar).
- every step is measured from the cpu default, not chained: interactions, unmeasured steps and
  the gap between the seed-0 base runs and the tables are the hatched "unexplained" remainder.

A method's panel is drawn only when at least one of its steps is measured; the markdown lists
every step of every method either way.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Sequence

import pandas as pd
import yaml

from analysis import metrics, paper, switches
from analysis.loading import load_trials
from ssr.core import files as atomic

MANIFEST = Path(__file__).resolve().parent.parent / "results" / "switches" / "waterfall.yaml"
OURS = MANIFEST.parent.parent / "cpu"   # the committed tables' trials
SIDES = ("base", "switch")
UP, DOWN, GREY = "#2ca02c", "#d62728", "#7f7f7f"
MEASURED, NOT_MEASURED, QUOTED, NO_SWITCH = ("measured", "not measured",
                                             "quoted, run not committed", "no switch")


class ManifestError(ValueError):
    """A waterfall manifest that cannot be used (one line: what and where)."""


@dataclass(frozen=True)
class Step:
    """One difference from the paper: its two seed-0 runs (folders beside the manifest)."""
    name: str
    paper: str                      # which run has the paper's / original's setting: base or switch
    why: str = ""                   # what differs, ours first
    base: str | None = None
    switch: str | None = None
    methods: tuple[str, ...] = ()   # () = every method of the manifest
    quoted: tuple[tuple[str, str], ...] = ()  # (method, the README's number) of a run whose
                                              # index is not committed ("*": every method)
    note: str = ""


    def quote(self, method: str) -> str:
        """The README's number for ``method`` ("" when none is quoted)."""
        q = dict(self.quoted)
        return q.get(method, q.get("*", ""))


@dataclass(frozen=True)
class Manifest:
    path: Path
    profile: str
    methods: tuple[str, ...]
    steps: tuple[Step, ...]
    null: dict[str, str] = field(default_factory=dict)  # base folder -> its rerun
    notes: tuple[str, ...] = ()
    # base folder -> runs of a change that should move nothing systematically
    perturbations: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def root(self) -> Path:
        return self.path.parent


def _folder(value: object, where: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value or "/" in value or value.startswith("."):
        raise ManifestError(f"{where}: {value!r} must be a folder name beside the manifest")
    return value


def load_manifest(path: Path | str = MANIFEST) -> Manifest:
    """The manifest at ``path``, checked: unknown keys, bad sides and folder paths raise
    :class:`ManifestError` naming the step."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ManifestError(f"{path}: cannot read the waterfall manifest ({e})") from None
    top = {"profile", "methods", "null_runs", "perturbation_runs", "steps", "notes"}
    if not isinstance(doc, dict) or set(doc) - top or "steps" not in doc:
        raise ManifestError(f"{path}: expected a mapping with keys {sorted(top)} (steps required)")
    keys = {f.name for f in fields(Step)}
    steps = []
    for i, raw in enumerate(doc["steps"] or []):
        where = f"{path.name} step {i + 1}"
        if not isinstance(raw, dict) or "name" not in raw or "paper" not in raw:
            raise ManifestError(f"{where}: a step needs at least name and paper")
        if set(raw) - keys:
            raise ManifestError(f"{where} ({raw['name']}): unknown key(s) {sorted(set(raw) - keys)}; "
                                f"valid: {sorted(keys)}")
        if raw["paper"] not in SIDES:
            raise ManifestError(f"{where} ({raw['name']}): paper must be base or switch; "
                                f"got {raw['paper']!r}")
        base, switch = (_folder(raw.get(k), f"{where} {k}") for k in SIDES)
        if (base is None) != (switch is None):
            raise ManifestError(f"{where} ({raw['name']}): give both base and switch, or neither")
        quoted = raw.get("quoted") or {}
        if isinstance(quoted, str):
            quoted = {"*": quoted}
        if not isinstance(quoted, dict):
            raise ManifestError(f"{where} ({raw['name']}): quoted must be a text or method: text")
        steps.append(Step(**{**raw, "base": base, "switch": switch, "quoted": tuple(quoted.items()),
                             "methods": tuple(raw.get("methods") or ())}))
    null = {_folder(k, f"{path.name} null_runs"): _folder(v, f"{path.name} null_runs")
            for k, v in (doc.get("null_runs") or {}).items()}
    perturbations = {}
    for k, v in (doc.get("perturbation_runs") or {}).items():
        where = f"{path.name} perturbation_runs"
        if not isinstance(v, list) or not v:
            raise ManifestError(f"{where}: {k}: expected a list of folders, got {v!r}")
        perturbations[_folder(k, where)] = tuple(_folder(f, where) for f in v)
    return Manifest(path, str(doc.get("profile", "cpu")), tuple(doc.get("methods") or ()),
                    tuple(steps), null, tuple(doc.get("notes") or ()), perturbations)


@dataclass(frozen=True)
class Perturbation:
    """A perturbation run against its base, for one method: how much a no-op change reshuffles."""
    name: str
    pairs: int
    up: int                         # pairs only the perturbed run won
    down: int                       # pairs only the base run won

    @property
    def discordant(self) -> int:
        return self.up + self.down

    @property
    def net(self) -> float:
        """pp: perturbed rate - base rate."""
        return 100 * (self.up - self.down) / self.pairs

    def text(self) -> str:
        return f"{self.discordant} of {self.pairs} ({_pp(self.net)} pp)"


@dataclass(frozen=True)
class StepResult:
    """A step for one method; counts and bars refer to its paired seed-0 trials."""
    step: Step
    status: str
    pairs: int = 0
    ours_only: int = 0              # pairs where only the run with our setting succeeded
    paper_only: int = 0             # ... only the run with the paper's setting
    bar: float = math.nan           # pp: ours-side rate - paper-side rate
    low: float = math.nan
    high: float = math.nan
    p: float = math.nan             # exact McNemar, two-sided
    null_discordant: int | None = None
    null_pairs: int = 0
    quote: str = ""                 # the README's number when the run is not committed
    perturbations: tuple[Perturbation, ...] = ()  # the base's perturbation runs with the method


@dataclass(frozen=True)
class Waterfall:
    """One method's walk: paper (pp) + the measured bars + remainder = ours (pp)."""
    method: str
    paper: float
    ours: float
    seeds: int
    steps: tuple[StepResult, ...]

    @property
    def explained(self) -> float:
        return sum(s.bar for s in self.steps if s.status == MEASURED)

    @property
    def remainder(self) -> float:
        return self.ours - self.paper - self.explained

    @property
    def drawn(self) -> bool:
        return any(s.status == MEASURED for s in self.steps)


class _Runs:
    """Switch-run folders beside the manifest, each loaded once (None: not committed), and their
    paired effects, each computed once (a base's floors serve every step measured from it)."""

    def __init__(self, root: Path):
        self.root, self._cache, self._effects = root, {}, {}

    def effect(self, base: str, run: str, method: str) -> dict | None:
        """``switches.paired_effect`` of run ``run`` against ``base`` for ``method`` (None when
        either is not committed)."""
        key = (base, run, method)
        if key not in self._effects:
            a, b = self(base), self(run)
            self._effects[key] = None if a is None or b is None else switches.paired_effect(a, b, method)
        return self._effects[key]

    def __call__(self, name: str) -> pd.DataFrame | None:
        if name not in self._cache:
            d = self.root / name
            rows = load_trials([d]) if d.is_dir() else None
            self._cache[name] = None if rows is None or rows.empty else rows
        return self._cache[name]


def perturbations(base: str, method: str, runs: _Runs,
                  named: dict[str, tuple[str, ...]]) -> tuple[Perturbation, ...]:
    """The committed perturbation runs of ``base`` that hold ``method``'s trials."""
    got = []
    for name in named.get(base, ()):
        eff = runs.effect(base, name, method)
        if eff and eff["pairs"]:
            b01, b10, _ = eff["mcnemar"]
            got.append(Perturbation(name, eff["pairs"], b01, b10))
    return tuple(got)


def measure(step: Step, method: str, runs: _Runs, null: dict[str, str],
            perturbed: dict[str, tuple[str, ...]] | None = None) -> StepResult:
    """One step's paired effect on ``method`` (:class:`StepResult`; its ``quote`` set)."""
    if step.base is None:
        return StepResult(step, NO_SWITCH)
    eff = runs.effect(step.base, step.switch, method)
    if eff is None or eff["pairs"] == 0:
        quote = step.quote(method)
        return StepResult(step, QUOTED if quote else NOT_MEASURED, quote=quote)
    b01, b10, p = eff["mcnemar"]  # b01: only the switched run succeeded
    ours_only, paper_only = (b01, b10) if step.paper == "base" else (b10, b01)
    bar, low, high = metrics.paired_difference_interval(ours_only, paper_only, eff["pairs"])
    floor, floor_pairs = None, 0
    ref = runs.effect(step.base, null[step.base], method) if step.base in null else None
    if ref is not None and ref["pairs"]:
        floor, floor_pairs = switches.discordant(ref), ref["pairs"]
    return StepResult(step, MEASURED, eff["pairs"], ours_only, paper_only, 100 * bar, 100 * low,
                      100 * high, p, floor, floor_pairs,
                      perturbations=perturbations(step.base, method, runs, perturbed or {}))


def build(manifest: Manifest, ours: dict[str, tuple[float, int]]) -> list[Waterfall]:
    """A :class:`Waterfall` per manifest method with a value in ``ours`` ({method: (success
    rate, policy seeds)}, fractions) and in the paper's Table 4."""
    runs, out = _Runs(manifest.root), []
    for m in manifest.methods:
        ref = paper.table4_values(m)["success_rate"]
        if m not in ours or ref is None:
            continue
        steps = tuple(measure(s, m, runs, manifest.null, manifest.perturbations)
                      for s in manifest.steps
                      if not s.methods or m in s.methods)
        out.append(Waterfall(m, 100 * ref, 100 * ours[m][0], ours[m][1], steps))
    return out


def ours_from_table4(table4: pd.DataFrame, profile: str) -> dict[str, tuple[float, int]]:
    """{method: (Table 4 success rate, policy seeds)} of ``profile``'s sim rows."""
    if table4.empty:
        return {}
    rows = table4[(table4["profile"] == profile) & (table4["env"] == "sim")]
    return {r["method"]: (float(r["success_rate"]), int(r["seeds"])) for r in rows.to_dict("records")}


# --- output ----------------------------------------------------------------------------------
def _label(method: str) -> str:
    return paper.METHOD_LABELS.get(method, method)


def _pp(v: float) -> str:
    return f"{v:+.1f}"


def _step_row(r: StepResult) -> str:
    s = r.step
    runs = f"{s.base} -> {s.switch}" if s.base else "-"
    what = f"{s.why} ({s.note})" if s.note else s.why
    if r.status != MEASURED:
        status = f"{r.status} (README: {r.quote})" if r.quote else r.status
        return f"| {s.name} | {what} | {status} | - | - | - | - | - | - | {runs} |"
    floor = (f"{r.null_discordant} of {r.null_pairs}" if r.null_discordant is not None
             else "not measured")
    shaken = "; ".join(x.text() for x in r.perturbations) or "not measured"
    return (f"| {s.name} | {what} | measured | {_pp(r.bar)} | [{_pp(r.low)}, {_pp(r.high)}] | "
            f"{r.ours_only + r.paper_only} of {r.pairs} (+{r.ours_only} / -{r.paper_only}) | {floor} | "
            f"{shaken} | {r.p:.3g} | {runs} |")


def _floor_line(w: Waterfall, manifest: Manifest) -> str:
    """The noise floor of each base run the method's measured steps use (a step not measured for
    this method, e.g. one only SSR-CCD ran, names no floor here)."""
    parts = []
    for base in sorted({r.step.base for r in w.steps if r.step.base and r.status == MEASURED}):
        rerun = manifest.null.get(base)
        got = next((r for r in w.steps if r.step.base == base and r.null_discordant is not None),
                   None)
        if rerun is None:
            parts.append(f"{base}: no null run named")
        elif got is None:
            parts.append(f"{base} run again ({rerun}): not measured")
        else:
            parts.append(f"{base} run again ({rerun}): {got.null_discordant} discordant pairs of "
                         f"{got.null_pairs}")
    line = "Noise floor: " + ("; ".join(parts) or "no step is measured") + "."
    shaken = {x.name: x for r in w.steps for x in r.perturbations}
    if shaken:
        line += " Perturbation floor: " + "; ".join(
            f"{x.name}: {x.discordant} discordant pairs of {x.pairs} (+{x.up} / -{x.down}, net "
            f"{_pp(x.net)} pp)" for x in shaken.values()) + "."
    return line


def markdown(falls: Sequence[Waterfall], manifest: Manifest) -> str:
    """waterfall.md: the conventions, then one table per method listing every step."""
    null = ", ".join(f"{v} (rerun of {k})" for k, v in manifest.null.items()) or "none named"
    shaken = ", ".join(f"{', '.join(v)} (of {k})" for k, v in manifest.perturbations.items()) \
        or "none named"
    lines = [
        "# The waterfall: from the paper's success to ours",
        "",
        f"Steps: `{manifest.path.parent.name}/{manifest.path.name}`; ours: these tables' Table 4 "
        f"success (profile {manifest.profile}, the mean over tasks of the mean over policy seeds). "
        "Each step's effect comes from two seed-0 sweeps that differ in that one setting, paired "
        "on identical scenes (`analysis/switches.py`).",
        "",
        "- Sign: a step's bar is (successes of the run with our setting - successes of the run "
        "with the paper's or the original code's setting) / pairs, in percentage points (pp). So "
        "the paper's value + every bar + the remainder = ours; a positive bar is a setting of "
        "ours that raises success relative to the paper's.",
        "- Interval: 95 %, exact given the discordant pairs (Clopper-Pearson on the share of "
        "discordant pairs won by our setting, times discordant / pairs); it excludes 0 exactly "
        "when the exact McNemar p is below 0.05.",
        "- Composition: every step is measured from the cpu default (its base run), none after "
        "another, so the steps do not compose exactly: their interactions, the steps not "
        "measured or only quoted, and the gap between the seed-0 base runs and these tables "
        "(other policy seeds, the protocol the tables were made under) are all in the "
        "unexplained remainder.",
        f"- Noise floor: the null run (the base sweep run again, nothing switched): {null}. Its "
        "discordant pairs against the base stand beside each step's; \"not measured\" while "
        "its index is not committed.",
        f"- Perturbation floor: runs of a change that should move nothing systematically: "
        f"{shaken}. Their discordant pairs (and net effect) against the base stand beside each "
        "step's: a same-machine rerun moves no outcome, but any change at all reshuffles many, "
        "so a step's discordant count is read against the perturbation's, and only its "
        "imbalance (the McNemar p) tells an effect from the reshuffle.",
        "",
    ]
    for w in falls:
        state = "drawn in waterfall.png" if w.drawn else "not drawn: no step measured yet"
        lines += [f"## {_label(w.method)} ({w.method}): paper {w.paper:.1f}% -> ours {w.ours:.1f}% "
                  f"({w.seeds} policy seed{'s' if w.seeds != 1 else ''}; {state})", "",
                  "| step | what differs (ours; paper / original) | status | bar (pp) | 95% interval (pp) "
                  "| discordant pairs (+ ours only / - paper's only) | null run: discordant "
                  "| perturbation: discordant (net) | McNemar p | runs: base -> switch |",
                  "|---|---|---|---|---|---|---|---|---|---|",
                  f"| paper | Table 4 | start | {w.paper:.1f}% | | | | | | |"]
        lines += [_step_row(r) for r in w.steps]
        lines += [f"| unexplained | everything not measured above, and the steps' interactions | "
                  f"remainder | {_pp(w.remainder)} | | | | | | |",
                  f"| ours | Table 4 of these tables | end | {w.ours:.1f}% | | | | | | |", "",
                  f"Measured steps sum to {_pp(w.explained)} pp of the {_pp(w.ours - w.paper)} pp "
                  f"between the paper and ours; {_pp(w.remainder)} pp is unexplained. "
                  + _floor_line(w, manifest), ""]
    if not falls:
        lines += ["No method of the manifest has a Table 4 row here (profile "
                  f"{manifest.profile}, sim) and a paper value.", ""]
    lines += [f"- {n}" for n in manifest.notes]
    return "\n".join(lines).rstrip() + "\n"


def figure(falls: Sequence[Waterfall]):
    """One horizontal waterfall per drawn method: the paper's value, each step (green: our
    setting raises success, red: lowers it; error bar: its 95 % interval), the unexplained
    remainder (hatched) and ours. Steps not measured are listed without a bar."""
    from matplotlib.patches import Patch

    from analysis.figure import plt  # Agg backend, set there
    drawn = [w for w in falls if w.drawn]
    rows = [len(w.steps) + 3 for w in drawn]
    fig, axes = plt.subplots(len(drawn), 1, figsize=(9.5, 0.42 * sum(rows) + 1.4 * len(drawn)),
                             gridspec_kw={"height_ratios": rows}, squeeze=False)
    for ax, w in zip(axes[:, 0], drawn):
        _panel(ax, w)
    axes[-1, 0].legend(handles=[Patch(color=UP, label="our setting raises success"),
                                Patch(color=DOWN, label="our setting lowers success"),
                                Patch(facecolor="none", edgecolor=GREY, hatch="///",
                                      label="unexplained remainder")],
                       fontsize=7, loc="lower right")
    return fig


def _panel(ax, w: Waterfall) -> None:
    labels, level, last = ["paper (Table 4)"], w.paper, 0  # last: the row of the last bar drawn
    ax.barh(0, w.paper, color=GREY)
    ax.text(w.paper + 0.8, 0, f"{w.paper:.1f}%", va="center", fontsize=8)

    def link(x: float, y: int) -> None:  # the running total, from the last bar down to row y
        ax.plot([x, x], [last + 0.4, y - 0.4], color=GREY, lw=0.7, ls=":")

    for y, r in enumerate(w.steps, start=1):
        labels.append(r.step.name)
        if r.status != MEASURED:
            ax.text(level + 0.8, y, r.status, va="center", fontsize=7, color=GREY, style="italic")
            continue
        link(level, y)
        end = level + r.bar
        ax.barh(y, r.bar, left=level, color=UP if r.bar >= 0 else DOWN)
        ax.errorbar(end, y, xerr=[[max(0.0, r.bar - r.low)], [max(0.0, r.high - r.bar)]],
                    fmt="none", ecolor="black", capsize=3, lw=1)
        floor = [f"null run {r.null_discordant}"] if r.null_discordant is not None else []
        floor += [f"perturbed {x.discordant}" for x in r.perturbations]
        floor_text = f" ({', '.join(floor)})" if floor else ""
        ax.text(max(level, level + r.high) + 0.8, y,
                f"{_pp(r.bar)} pp [{_pp(r.low)}, {_pp(r.high)}]\n"
                f"{r.ours_only + r.paper_only} discordant{floor_text}", va="center", fontsize=7)
        level, last = end, y
    y = len(w.steps) + 1
    labels += ["unexplained", "ours"]
    link(level, y)
    ax.barh(y, w.remainder, left=level, facecolor="none", hatch="///",
            edgecolor=UP if w.remainder >= 0 else DOWN)
    ax.text(max(level, level + w.remainder) + 0.8, y, f"{_pp(w.remainder)} pp", va="center",
            fontsize=7)
    last = y
    link(w.ours, y + 1)
    ax.barh(y + 1, w.ours, color="#1f77b4")
    ax.text(w.ours + 0.8, y + 1, f"{w.ours:.1f}%", va="center", fontsize=8)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("success (%); each step in percentage points of its paired seed-0 trials")
    ax.set_title(f"{_label(w.method)} ({w.method}): paper {w.paper:.1f}% -> ours {w.ours:.1f}% "
                 "(a bar: our setting minus the paper's; error bar: 95% interval)", fontsize=9)
    ax.grid(axis="x", alpha=0.3)


def write_waterfall(table4: pd.DataFrame, out: Path, manifest: Path | str = MANIFEST) -> list[Path]:
    """waterfall.md (and waterfall.png when a panel is drawn) in ``out`` for the manifest's
    methods that ``table4`` holds on its profile; [] when it holds none. Returns the paths."""
    man = load_manifest(manifest)
    falls = build(man, ours_from_table4(table4, man.profile))
    if not falls:
        return []
    paths = [atomic.write_text(Path(out) / "waterfall.md", markdown(falls, man))]
    if any(w.drawn for w in falls):
        from analysis.figure import _save
        paths += _save(figure(falls), Path(out) / "waterfall.png")
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs_dirs", nargs="*", type=Path, help="sweep folders (ours), e.g. results/cpu")
    ap.add_argument("--trials", action="append", default=[], type=Path,
                    help="external per-trial table (.csv or .parquet); repeatable")
    ap.add_argument("--manifest", type=Path, default=MANIFEST, help="the steps (default %(default)s)")
    ap.add_argument("--out", type=Path, help="write waterfall.md and waterfall.png here")
    args = ap.parse_args(argv)
    from analysis import tables
    try:
        man = load_manifest(args.manifest)
    except ManifestError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    trials, rc = tables.load_or_explain(list(args.runs_dirs) or [OURS], args.trials)
    if trials is None:
        return rc
    table4 = tables.build_table4(trials)
    falls = build(man, ours_from_table4(table4, man.profile))
    print(markdown(falls, man), end="")
    if args.out is not None:
        if msg := tables.output_dir_error(args.out):
            print(f"error: {msg}", file=sys.stderr)
            return 2
        for p in write_waterfall(table4, args.out, args.manifest):
            print(f"wrote {p}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
