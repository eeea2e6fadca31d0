"""The grid study's paired comparison (issue 21): sweeps on a grid profile against the cpu grid's.

    python analysis/grid_study.py BASE GRID [GRID ...] [--checkpoints checkpoints]

BASE and each GRID are sweep folders, or committed result folders holding an ``index.jsonl``
(``results/cpu``, ``results/grid-grid96``). Each must hold one profile. A grid profile changes
only the action grid, and the initial scene depends on the trial seed alone. So trial t of a fold
is the same scene on every grid: trials pair on (fold, env, policy_seed, trial), and a pair whose
scene seeds differ is an error, not a pair.

For every method that both folders hold, one row per grid gives:

- per task, the successes base -> grid of the paired trials, and the pooled exact McNemar p
  with the discordant pairs (+ grid only / - base only);
- the tie rate base -> grid: the share of SSR pair decisions with an exact tie at the minimum
  score (``analysis.summary.tie_rate``; "-" for methods that record none);
- the median seconds per action base -> grid (``wall_s / n_actions`` of each trial: the decision
  and the physics together; ``python -m ssr.bench ssr profile=<grid>`` times the decision alone).

With ``--checkpoints DIR``, a second table gives each profile's training speed from the sidecars
in ``DIR/<profile>/``: SPOT-Q actions/s (``actions / wall_time_s``, validations included) and
TransporterNet seconds per step (``s_per_step``), the median over the sidecars found.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import switches
from analysis.loading import load_trials
from analysis.summary import tie_rate
from ssr.core.config import TASKS, checkpoint_folder_of

SCENE_KEY = ["fold", "env", "policy_seed", "trial"]
PRETRAININGS = ("spotq", "transporter")   # a sidecar's kind (older TransporterNet sidecars: its method)


class GridStudyError(ValueError):
    """The folders cannot be compared as grids (no rows, mixed profiles, other scenes)."""


def profile_of(rows: pd.DataFrame, source: str) -> str:
    """The one profile of a folder's rows (a GridStudyError if none or several)."""
    profiles = sorted(set(rows["profile"])) if len(rows) else []
    if len(profiles) != 1:
        raise GridStudyError(f"{source}: expected the trials of one profile, found "
                             f"{profiles or 'no trials'}; pass one sweep folder per grid")
    return profiles[0]


def paired_grid(base: pd.DataFrame, grid: pd.DataFrame, method: str) -> dict:
    """:func:`analysis.switches.paired_effect` on (fold, env, policy_seed, trial), scenes checked.

    Adds "tie_rate" and "s_per_action", each a (base, grid) pair over the paired trials (NaN when
    the rows record no ties or no actions)."""
    eff = switches.paired_effect(base, grid, method, key=SCENE_KEY)
    m = eff["merged"]
    if "seed_a" in m and (m["seed_a"] != m["seed_b"]).any():
        bad = m.loc[m["seed_a"] != m["seed_b"], SCENE_KEY].iloc[0].to_dict()
        raise GridStudyError(f"{method}: trial {bad} has another scene seed on the two grids "
                             "(they were made by different scene code); rerun both from one commit")
    eff["tie_rate"] = tuple(tie_rate(_side(m, s)) for s in "ab")
    eff["s_per_action"] = tuple(_median_s_per_action(_side(m, s)) for s in "ab")
    return eff


def _side(merged: pd.DataFrame, side: str) -> pd.DataFrame:
    """One side's columns of a merged frame, under their own names."""
    cols = {c: c[:-2] for c in merged.columns if c.endswith(f"_{side}")}
    return merged[list(cols)].rename(columns=cols)


def _median_s_per_action(rows: pd.DataFrame) -> float:
    if "wall_s" not in rows or "n_actions" not in rows:
        return math.nan
    wall = pd.to_numeric(rows["wall_s"], errors="coerce")
    n = pd.to_numeric(rows["n_actions"], errors="coerce")
    ok = wall.notna() & (n > 0)
    return float(np.median(wall[ok] / n[ok])) if ok.any() else math.nan


def _pair(values: tuple[float, float], fmt: str) -> str:
    return " -> ".join("-" if not math.isfinite(v) else format(v, fmt) for v in values)


def comparison_table(base: pd.DataFrame, grids: dict[str, pd.DataFrame]) -> list[str]:
    """Markdown lines: one row per (method, grid) that shares scenes with the base."""
    lines = ["| method | grid | " + " | ".join(TASKS) + " | pairs | McNemar p (pooled) | tie rate | s / action |",
             "|---|---|" + "---|" * (len(TASKS) + 4)]
    for method in sorted(set(base["method"])):
        for name, grid in grids.items():
            eff = paired_grid(base, grid, method)
            if not eff["pairs"]:
                continue
            cells = [f"{eff['tasks'][t][1]} -> {eff['tasks'][t][2]} of {eff['tasks'][t][0]}"
                     if t in eff["tasks"] else "-" for t in TASKS]
            b01, b10, p = eff["mcnemar"]
            lines.append(f"| {method} | {name} | " + " | ".join(cells) + f" | {eff['pairs']} | "
                         f"{p:.3g} (+{b01} / -{b10}) | {_pair(eff['tie_rate'], '.1%')} | "
                         f"{_pair(eff['s_per_action'], '.2f')} |")
    return lines


def training_speed(checkpoints: Path, profile: str) -> dict[str, tuple[float, int]]:
    """{"spotq actions/s" | "transporter s/step": (median, sidecars)} from ``checkpoints/<profile>``
    (``profile``: a checkpoint folder, ``ssr.core.config.checkpoint_folder_of``).

    A sidecar counts by what it says it is, not by its file name (fine-tunings, kind
    ``spotq-finetune``, are not a pretraining's speed). A sidecar that is not JSON or lacks the
    fields is an error naming it (a corrupt sidecar must not drop out of a speed figure unnoticed)."""
    out: dict[str, list[float]] = {"spotq actions/s": [], "transporter s/step": []}
    for path in sorted((checkpoints / profile).glob("*.json")):
        try:
            side = json.loads(path.read_text())
            kind = side.get("kind") or side.get("method")
            if kind not in PRETRAININGS:
                continue
            if kind == "spotq":
                out["spotq actions/s"].append(float(side["actions"]) / float(side["wall_time_s"]))
            else:
                out["transporter s/step"].append(float(side["s_per_step"]))
        except (ValueError, KeyError, TypeError, AttributeError, ZeroDivisionError) as e:
            raise GridStudyError(f"{path}: not a training sidecar with actions, wall_time_s or "
                                 f"s_per_step ({e}); regenerate it or move it aside") from e
    return {k: (float(np.median(v)), len(v)) for k, v in out.items() if v}


def speed_table(checkpoints: Path, profiles: list[str]) -> list[str]:
    lines = ["| profile | SPOT-Q actions/s (sidecars) | TransporterNet s/step (sidecars) |", "|---|---|---|"]
    for profile in profiles:
        speed = training_speed(checkpoints, checkpoint_folder_of(profile))
        cells = [f"{speed[k][0]:.2f} ({speed[k][1]})" if k in speed else "no sidecar"
                 for k in ("spotq actions/s", "transporter s/step")]
        lines.append(f"| {profile} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base", help="the cpu grid's sweep or result folder")
    ap.add_argument("grids", nargs="+", help="a grid profile's sweep or result folder, one per grid")
    ap.add_argument("--checkpoints", type=Path, help="checkpoint root with <profile>/ folders "
                    "(training speed from the sidecars)")
    args = ap.parse_args(argv)
    try:
        base = load_trials([args.base])
        base_profile = profile_of(base, args.base)
        grids = {}
        for d in args.grids:
            rows = load_trials([d])
            grids[profile_of(rows, d)] = rows
        lines = comparison_table(base, grids)
        if len(lines) == 2:
            raise GridStudyError(f"no method of {args.base} has a trial on a scene of {', '.join(args.grids)}")
        if args.checkpoints is not None:
            lines += [""] + speed_table(args.checkpoints, list(dict.fromkeys([base_profile, *grids])))
    except GridStudyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
