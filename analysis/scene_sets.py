"""The tables on each scene set and pooled (``analysis.loading.SCENE_SETS``: test = trials 0-49,
replication = 50-99, other = the rest), for ``analysis/tables.py``.

Rows of one set give the tables as they always were. Rows of several give each table on each set
and on every set pooled, stacked with a ``scenes`` column, a table of the sets on which each of
the paper's orderings holds (``orderings.across_scene_sets``), and their own documents (markdown,
json, csv; latex lays out one set) and files.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Sequence

import pandas as pd

from analysis import orderings, render
from analysis.loading import (
    POOLED_SCENES,
    SCENE_COL,
    SCENE_SETS,
    describe_scene_set,
    in_scene_set,
    scene_sets_present,
)
from ssr.core import files as atomic

# Each stacked table's row key: a key's rows of every set stand together, in the sets' order.
ROW_KEYS = {"table2": ("profile", "env", "task", "method"), "table4": ("profile", "env", "method"),
            "table5": ("profile", "env", "task"),
            "comparisons": ("method_a", "method_b", "profile", "env", "task"),
            "orderings": ("profile", "ordering", "task")}
ACROSS = "orderings_across_sets"
ACROSS_TITLE = ("The paper's orderings on each scene set (sim success): a finding that holds on one "
                "set only is reported as such; pooled is shown but is not a set of its own")


def build_by_scenes(trials: pd.DataFrame, build_all: Callable[..., dict[str, pd.DataFrame]],
                    family: Sequence[tuple[str, str]] | None = None) -> dict[str, pd.DataFrame]:
    """``build_all`` (``analysis.tables.build_all``: the tables of some checked rows, a family
    of comparisons and the set's name) when the rows hold one scene set (``loading.SCENE_SETS``): the tables
    as they were before scene sets. With several: each table built on each set and on every set
    pooled, stacked with a SCENE_COL first column (each row beside the same row of the other
    sets), plus ACROSS (``orderings.across_scene_sets``) and "scene_sets" (one row per set:
    its trial range, trial rows and scenes per task). Paired tests pair trial t with trial t
    inside a set and are Holm-adjusted per set; a pooled interval resamples all the scenes of a
    task as one set (test + replication: 100 per task).
    """
    sets = scene_sets_present(trials)
    if len(sets) < 2:
        return build_all(trials, family)
    built = {s: build_all(in_scene_set(trials, s), family, s) for s in sets}
    built[POOLED_SCENES] = build_all(trials, family, POOLED_SCENES)
    out = {name: _stack({s: t[name] for s, t in built.items()}, keys) for name, keys in ROW_KEYS.items()}
    out[ACROSS] = orderings.across_scene_sets(out["orderings"], sets)
    out["scene_sets"] = _scene_set_rows(trials, sets)
    return out


def _stack(frames: dict[str, pd.DataFrame], keys: Sequence[str]) -> pd.DataFrame:
    """The non-empty frames (set -> rows) as one, SCENE_COL first; the rows of one key together
    in the sets' order, the keys in the order the pooled frame (then the others) lists them."""
    have = [df.assign(**{SCENE_COL: s}) for s, df in frames.items() if not df.empty]
    if not have:
        return pd.DataFrame()
    out = pd.concat(have, ignore_index=True)
    out = out[[SCENE_COL, *(c for c in out.columns if c != SCENE_COL)]]
    key = list(zip(*(out[k] for k in keys)))
    first: dict[tuple, int] = {}
    pooled = [i for i, s in enumerate(out[SCENE_COL]) if s == POOLED_SCENES]
    for i in [*pooled, *range(len(out))]:
        first.setdefault(key[i], len(first))
    sets = list(frames)
    rank = [(first[k], sets.index(s)) for k, s in zip(key, out[SCENE_COL])]
    return out.iloc[sorted(range(len(out)), key=rank.__getitem__)].reset_index(drop=True)


def _scene_set_rows(trials: pd.DataFrame, sets: Sequence[str]) -> pd.DataFrame:
    """One row per set and pooled: name, description, first/last trial (None where open),
    trial rows, and the most scenes (distinct trials) any task has in it."""
    rows = []
    for s in (*sets, POOLED_SCENES):
        own, span = in_scene_set(trials, s), SCENE_SETS.get(s)
        rows.append({SCENE_COL: s, "description": " + ".join(sets) if s == POOLED_SCENES
                     else describe_scene_set(s), "first_trial": span[0] if span else None,
                     "last_trial": span[-1] if span else None, "trials": len(own),
                     "scenes_per_task": int(own.groupby("task")["trial"].nunique().max())})
    return pd.DataFrame(rows).astype({"first_trial": "Int64", "last_trial": "Int64"})


def has_scene_sets(tables: dict[str, pd.DataFrame]) -> bool:
    """The tables are :func:`build_by_scenes`'s of several scene sets."""
    return "scene_sets" in tables


def pooled(df: pd.DataFrame) -> pd.DataFrame:
    """A stacked table's pooled rows without SCENE_COL (a one-set table as it is)."""
    if SCENE_COL not in df.columns:
        return df
    return df[df[SCENE_COL] == POOLED_SCENES].drop(columns=SCENE_COL).reset_index(drop=True)


def pick_scenes(trials: pd.DataFrame, name: str) -> tuple[pd.DataFrame | None, str | None]:
    """(the rows of scene set ``name``, None), or (None, a one-line reason) when it has none."""
    own = in_scene_set(trials, name)
    if not own.empty:
        return own, None
    held = ", ".join(f"{s} ({describe_scene_set(s)})" for s in scene_sets_present(trials))
    return None, f"--scenes {name}: these runs have no trial in it ({describe_scene_set(name)}); they hold {held}"


def scene_note(tables: dict[str, pd.DataFrame]) -> str:
    """The markdown's line on the sets: each one's trials and scenes per task, and the rules."""
    sets = ", ".join(f"{r[SCENE_COL]} = {r['description']} ({r['scenes_per_task']} scenes per task)"
                     for r in tables["scene_sets"].to_dict("records"))
    return (f"> scene sets: {sets}. Paired tests pair trial t with trial t within a set and are "
            "Holm-adjusted per set; pooled intervals resample all of a task's scenes together.\n\n")


def _scene_shown(tables: dict[str, pd.DataFrame], name: str) -> pd.DataFrame:
    """``render.shown_frame`` with a Scenes column after Profile (ACROSS: its own layout)."""
    if name == ACROSS:
        return orderings.display_across_sets(tables[ACROSS]) if not tables[ACROSS].empty else pd.DataFrame()
    shown = render.shown_frame(tables, name)
    if not shown.empty:
        df = tables["table4" if name == "table4_costs" else name]
        shown.insert(shown.columns.get_loc("Profile") + 1, "Scenes", df[SCENE_COL].tolist())
    return shown


def _scene_names(tables: dict[str, pd.DataFrame]) -> list[str]:
    """The shown tables of a scene-set document, those of render.OPTIONAL only when non-empty."""
    return [n for n in (*render.SHOWN, ACROSS) if n not in (*render.OPTIONAL, ACROSS)
            or not tables.get(n, pd.DataFrame()).empty]


def _scene_long_table(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """``render.long_table`` of each set, with a SCENE_COL column after profile, then ACROSS's
    per-set holds_on_mean and holds_every_seed (1/0; empty where the set has no row)."""
    parts = []
    for s in tables["scene_sets"][SCENE_COL]:
        own = {n: df[df[SCENE_COL] == s].drop(columns=SCENE_COL) if not df.empty else df
               for n, df in tables.items() if n in ROW_KEYS}
        parts.append(render.long_table(own).assign(**{SCENE_COL: s}))
    rows = [dict(table=ACROSS, method=r["ordering"], fold=r["task"], env=orderings.SIM_ENV,
                 profile=r["profile"], **{SCENE_COL: s}, metric=m, value=None if v is None else float(v))
            for r in tables[ACROSS].to_dict("records") for m in ("holds_on_mean", "holds_every_seed")
            for s, v in r[m].items()]
    out = pd.concat([*parts, pd.DataFrame(rows)], ignore_index=True)
    cols = list(render.LONG_COLUMNS)
    cols.insert(cols.index("profile") + 1, SCENE_COL)
    out = out[cols]
    out["policy_seed"] = out["policy_seed"].astype("Int64")
    return out


def scene_document(tables: dict[str, pd.DataFrame], fmt: str, notes: Sequence[str] = ()) -> str:
    """``render.document`` of :func:`build_by_scenes`'s several-set tables (markdown, json,
    csv; latex lays out one set: tables.py --scenes picks it)."""
    if fmt == "json":
        base = render.json_document(tables, notes)
        doc = {"profiles": base.pop("profiles"), "scene_sets": render.records(tables["scene_sets"]),
               **base, ACROSS: render.records(tables[ACROSS])}
        return json.dumps(doc, allow_nan=False, indent=1) + "\n"
    if fmt == "csv":
        return _scene_long_table(tables).to_csv(index=False)
    if fmt != "markdown":
        raise ValueError(f"scene sets are shown in markdown, json or csv, not {fmt}")
    head = "".join(f"> warning: {n}\n\n" for n in notes) + scene_note(tables)
    return head + "".join(f"# {render.TITLES.get(n, ACROSS_TITLE)}\n{render.render(_scene_shown(tables, n))}\n"
                          for n in _scene_names(tables))


def write_scene_files(tables: dict[str, pd.DataFrame], fmt: str, out: Path, text: str) -> list[Path]:
    """``render.write_files`` for several scene sets: tables.<ext> (``text``) and, except for
    csv, one file per shown table (json: its rows, SCENE_COL included; markdown: ACROSS under
    the orderings in orderings.md)."""
    paths = [out / f"tables.{render.EXT[fmt]}"]
    atomic.write_text(paths[0], text)
    if fmt == "csv":
        return paths
    for n in _scene_names(tables):
        if (fmt == "json" and n == "table4_costs") or (fmt != "json" and n == ACROSS):
            continue  # table4.json holds the cost columns; orderings.md holds ACROSS
        path = out / f"{n}.{render.EXT[fmt]}"
        if fmt == "json":
            body = json.dumps(render.records(tables[n]), allow_nan=False, indent=1) + "\n"
        else:
            body = render.render(_scene_shown(tables, n))
            if n == "orderings" and not tables[ACROSS].empty:
                body += f"\n{ACROSS_TITLE}:\n\n{render.render(_scene_shown(tables, ACROSS))}"
        atomic.write_text(path, body)
        paths.append(path)
    return paths
