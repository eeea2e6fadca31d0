"""Figure 6 (Table 4 as grouped bars) and performance profiles, as PNG and PDF (matplotlib, Agg).

Figure 6: one panel per (profile, env); one group per registered metric
(``analysis.metrics.METRICS``: Trials, Efficiency, Progress, Recoveries) with one bar per
method, each method in the same colour in every panel. Error bars: each metric's interval (the
success interval: Wilson, or the seed bootstrap; the action-efficiency and recovery intervals),
or +-1 SE for a metric shown with one (progress); they are clamped so that no bound crosses its
bar (a NaN bound draws no bar end). Dots: the per-seed values when a method has several policy
seeds. Black diamonds: the paper's Table 4 value on the sim panel; hollow diamonds: the paper's
Table 5 (real robot) averages on SSR-CCD's bar in a shifted or real panel.

Performance profiles (Agarwal et al. 2021): per method, the fraction of runs (a run: one task x
policy seed) whose success rate exceeds each threshold tau in [0, 1].
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from analysis import metrics, paper  # noqa: E402
from ssr.core import files as atomic  # noqa: E402

_PALETTE = plt.get_cmap("tab10").colors


def method_colours(methods) -> dict[str, tuple]:
    """A fixed colour per method: paper order first, others alphabetically after them."""
    extra = sorted(set(methods) - set(paper.METHOD_ORDER))
    names = list(paper.METHOD_ORDER) + extra
    return {m: _PALETTE[i % len(_PALETTE)] for i, m in enumerate(names)}


def _num(v: object) -> float:
    try:
        return math.nan if v is None or pd.isna(v) else float(v)
    except (TypeError, ValueError):
        return math.nan


def error_lengths(value: float, low: float, high: float) -> tuple[float, float]:
    """(below, above) error-bar lengths, never negative; NaN when a bound is unknown."""
    if not (math.isfinite(value) and math.isfinite(low) and math.isfinite(high)):
        return math.nan, math.nan
    return max(0.0, value - low), max(0.0, high - value)


def _bounds(row: pd.Series, metric: metrics.Metric) -> tuple[float, float]:
    """The error bar's (low, high): the metric's interval, else value +- SE, else NaN."""
    if metric.ci_columns:
        low, high = metric.ci_columns
        return _num(row.get(low)), _num(row.get(high))
    if metric.se is None:
        return math.nan, math.nan
    v, se = _num(row.get(metric.name)), _num(row.get(metric.se))
    return v - se, v + se


def _panel_title(profile: str, env: str) -> str:
    kind = "" if env == "sim" else (" (sim-to-real proxy)" if env == "shifted" else " (real)")
    return f"env {env}{kind}, profile {profile}: average over tasks"


def _draw_panel(ax, rows: pd.DataFrame, colours: dict, env: str) -> None:
    shown = tuple(metrics.METRICS.values())
    keys = [m.name for m in shown]
    x = np.arange(len(shown))
    width = 0.8 / max(1, len(rows))
    drew_paper = drew_t5 = drew_seeds = False
    for i, (_, row) in enumerate(rows.iterrows()):
        pos = x - 0.4 + width * (i + 0.5)
        vals = np.array([_num(row.get(k)) for k in keys])
        ax.bar(pos, vals, width, color=colours[row["method"]], label=row["method"])
        for j, m in enumerate(shown):
            below, above = error_lengths(vals[j], *_bounds(row, m))
            if math.isfinite(below):
                ax.errorbar([pos[j]], [vals[j]], yerr=[[below], [above]], fmt="none",
                            ecolor="black", capsize=3, lw=1)
        seeds = row.get("seed_values") if isinstance(row.get("seed_values"), dict) else {}
        if len(seeds) > 1:
            for j, k in enumerate(keys):
                pts = [_num(v.get(k)) for v in seeds.values()]
                pts = [p for p in pts if math.isfinite(p)]
                offs = np.linspace(-0.25, 0.25, len(pts)) * width if len(pts) > 1 else [0.0]
                ax.scatter(pos[j] + np.asarray(offs), pts, s=10, color="white",
                           edgecolors="black", linewidths=0.7, zorder=4,
                           label=None if drew_seeds else "per-seed value")
                drew_seeds = True
        ref = np.array([_num(row.get(f"paper_{k}")) for k in keys])
        if np.isfinite(ref).any():
            ax.scatter(pos, ref, marker="D", color="black", s=14, zorder=5,
                       label=None if drew_paper else "paper (Table 4)")
            drew_paper = True
        if env != "sim" and row["method"] == "ssr_ccd":
            t5 = paper.table5_values("average")
            ref5 = np.array([_num(t5.get(k)) for k in keys])
            ax.scatter(pos, ref5, marker="D", facecolors="none", edgecolors="black", s=24,
                       zorder=5, label=None if drew_t5 else "paper (Table 5, real robot)")
            drew_t5 = True
    ax.set_xticks(x, [m.short or m.label for m in shown])
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("metric (average over tasks)")
    ax.set_ylabel("fraction (0 to 1)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=4,
              frameon=False)


def write_figure6(table4: pd.DataFrame, path: Path | str) -> Path:
    """Draw the Table 4 rows (one panel per profile and env) to ``path`` (PNG); return it."""
    return _save(figure6(table4), Path(path))[0]


def figure6(table4: pd.DataFrame) -> plt.Figure:
    """The Figure 6 matplotlib figure of the Table 4 rows (the caller closes or saves it)."""
    if table4.empty:
        raise ValueError("Figure 6 needs at least one Table 4 row")
    profiles = table4["profile"] if "profile" in table4 else pd.Series(["unknown"] * len(table4))
    t4 = table4.assign(profile=profiles.to_numpy())
    panels = list(dict.fromkeys(zip(t4["profile"], t4["env"])))
    colours = method_colours(t4["method"])
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 5.0), squeeze=False)
    for ax, (pr, env) in zip(axes[0], panels):
        rows = t4[(t4["profile"] == pr) & (t4["env"] == env)].reset_index(drop=True)
        _draw_panel(ax, rows, colours, env)
        ax.set_title(_panel_title(pr, env), fontsize=10)
    return fig


def write_profiles(scores: pd.DataFrame, path: Path | str) -> Path:
    """Performance profiles from run scores (``analysis.summary.run_scores``) to ``path``."""
    return _save(profiles_figure(scores), Path(path))[0]


def profiles_figure(scores: pd.DataFrame, n_tau: int = 201) -> plt.Figure:
    """One performance-profile panel per (profile, env) of the run scores."""
    if scores.empty:
        raise ValueError("performance profiles need at least one run score")
    taus = np.linspace(0.0, 1.0, n_tau)
    panels = list(dict.fromkeys(zip(scores["profile"], scores["env"])))
    colours = method_colours(scores["method"])
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.2), squeeze=False)
    for ax, (pr, env) in zip(axes[0], panels):
        own = scores[(scores["profile"] == pr) & (scores["env"] == env)]
        methods = sorted(set(own["method"]), key=lambda m: (
            paper.METHOD_ORDER.index(m) if m in paper.METHOD_ORDER else len(paper.METHOD_ORDER),
            m))
        for m in methods:
            runs = own[own["method"] == m]["score"].to_numpy(float)
            frac = metrics.performance_profile(runs, taus)
            ax.step(taus, frac, where="post", color=colours[m], lw=1.8,
                    label=f"{m} ({len(runs)} runs)")
        ax.set_xlim(0, 1)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("success-rate threshold τ")
        ax.set_ylabel("fraction of runs with success > τ")
        ax.set_title(f"performance profile, env {env}, profile {pr}\n(a run: one task × "
                     "policy seed)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    return fig


def write_figures(table4: pd.DataFrame, scores: pd.DataFrame, out: Path) -> list[Path]:
    """figure6.png, figure6.pdf, profiles.png and profiles.pdf in ``out`` (each figure drawn
    once); returns the paths."""
    return (_save(figure6(table4), out / "figure6.png", out / "figure6.pdf")
            + _save(profiles_figure(scores), out / "profiles.png", out / "profiles.pdf"))


def _save(fig, *paths: Path) -> list[Path]:
    """Save ``fig`` to each path (the format from its suffix), close it; returns the paths. A PDF
    carries no creation date, so the same tables give the same bytes."""
    fig.tight_layout()
    for p in paths:
        with atomic.replacing(p) as tmp:   # a reader never sees half a figure
            fig.savefig(tmp, dpi=120, **({"metadata": {"CreationDate": None}} if p.suffix == ".pdf" else {}))
    plt.close(fig)
    return list(paths)
