"""Figure 6 style grouped bar chart of the Table 4 test metrics (matplotlib, Agg backend).

One panel per env; four metric groups (Trials, Efficiency, Progress, Recoveries) with one bar
per method. Error bars: the Wilson 95 % interval for Trials and +-1 SE for Progress. Black
diamonds mark the paper's value where it has one.
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

METRICS = (("Trials", "success_rate"), ("Efficiency", "action_efficiency"),
           ("Progress", "progress"), ("Recoveries", "recovery"))


def _num(v: object) -> float:
    return math.nan if v is None or pd.isna(v) else float(v)


def _errors(row: pd.Series) -> tuple[list[int], np.ndarray]:
    """Metric indices with an error bar and their (2, k) below/above lengths."""
    s, se = _num(row["success_rate"]), _num(row["progress_se"])
    idx, err = [0], [(s - _num(row["success_ci_low"]), _num(row["success_ci_high"]) - s)]
    if math.isfinite(se):
        idx, err = idx + [2], err + [(se, se)]
    return idx, np.array(err).T


def write_figure6(table4: pd.DataFrame, path: Path | str) -> Path:
    """Draw the Table 4 rows (one panel per env) to ``path`` (PNG) and return it."""
    if table4.empty:
        raise ValueError("write_figure6 needs at least one Table 4 row")
    path = Path(path)
    envs = list(dict.fromkeys(table4["env"]))
    fig, axes = plt.subplots(1, len(envs), figsize=(7 * len(envs), 4), squeeze=False)
    x = np.arange(len(METRICS))
    for ax, env in zip(axes[0], envs):
        rows = table4[table4["env"] == env].reset_index(drop=True)
        width = 0.8 / len(rows)
        for i, row in rows.iterrows():
            pos = x - 0.4 + width * (i + 0.5)
            vals = [_num(row[k]) for _, k in METRICS]
            ax.bar(pos, vals, width, label=row["method"])
            idx, err = _errors(row)
            ax.errorbar(pos[idx], np.array(vals)[idx], yerr=err, fmt="none", ecolor="black",
                        capsize=3, lw=1)
            ref = [_num(row.get(f"paper_{k}")) for _, k in METRICS]
            ax.scatter(pos, ref, marker="D", color="black", s=14, zorder=3,
                       label="paper" if i == 0 and any(map(math.isfinite, ref)) else None)
        ax.set_xticks(x, [name for name, _ in METRICS])
        ax.set_ylim(0, 1.05)
        kind = "" if env == "sim" else (" — sim-to-real proxy" if env == "shifted" else " — real")
        ax.set_title(f"env: {env}{kind} (average over tasks)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
