"""The report's provenance section (``analysis/report.py``): what made the runs, and with what.

- Commands: the sweep's own command lines where the runs folder keeps them (Hydra's
  ``.hydra/<time>/multirun.yaml`` of each ``python -m ssr.sweep``, or a ``provenance.json``
  ``{"commands": [...]}`` or the command lines in the code blocks of a ``README.md`` in the
  folder); otherwise the equivalent sweep commands rebuilt from the rows (methods, folds, policy
  seeds, env, profile and trials per fold), said to be rebuilt. The checkpoints' own commands come
  from their sidecars (``make_cmd``).
- Code and packages: the ``provenance`` metadata of the records (git commit, package versions,
  python, platform), one record read per (method, fold, policy seed, env) cell.
- Checkpoints: the sidecars (``<checkpoints>/<profile>/<name>.json``) of the checkpoints each
  built-in method loads for the rows' folds and policy seeds (:func:`uses`), and of any that the
  records' provenance names by sha256; each with its sha256 checked against the file and against
  the records, its commit and its command, and its learning curve (``<name>.curve.png`` copied
  into the report; TransporterNet and fine-tuning losses drawn from their sidecars).

Every file read here lies inside a runs folder or the checkpoints folder
(``analysis.report_inputs.inside``).
"""
from __future__ import annotations

import html
import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import pandas as pd

from analysis.report_inputs import Assets, Source, href, inside

TASK_ORDER = ("stack", "row", "unstack", "vertical_square")
SWEEP = "python -m ssr.sweep"
COMMAND_STARTS = ("python ", "python3 ", "make ", "ssr-", ".venv/bin/python ")


# --- commands ----------------------------------------------------------------------------------
def hydra_commands(root: Path) -> list[tuple[str, str]]:
    """[(command, when)] of every ``python -m ssr.sweep`` that wrote into ``root`` (its Hydra
    ``.hydra/<YYYYmmdd-HHMMSS>/multirun.yaml``)."""
    import yaml

    out = []
    for f in sorted(root.glob(".hydra/*/multirun.yaml")):
        if inside(f, root) is None:
            continue
        try:
            cfg = yaml.safe_load(f.read_text(encoding="utf-8")) or {}
            hy = cfg.get("hydra", {})
            ov = hy.get("overrides", {})
            args = [str(a) for a in (ov.get("hydra") or []) + (ov.get("task") or [])]
            app = (hy.get("help") or {}).get("app_name") or "ssr.sweep"
        except (OSError, ValueError, AttributeError, yaml.YAMLError):
            continue
        stamp = f.parent.name
        when = f"{stamp[:4]}-{stamp[4:6]}-{stamp[6:8]} {stamp[9:11]}:{stamp[11:13]}" \
            if len(stamp) == 15 and stamp[8] == "-" else stamp
        out.append((" ".join([f"python -m {app}", *map(shlex.quote, args)]), when))
    return out


def folder_commands(root: Path) -> list[str]:
    """Command lines a runs folder states: ``provenance.json``'s ``commands``, else the command
    lines in the fenced code blocks of its ``README.md``."""
    f = inside(root / "provenance.json", root)
    if f is not None:
        try:
            cmds = json.loads(f.read_text(encoding="utf-8")).get("commands")
            if isinstance(cmds, list) and all(isinstance(c, str) for c in cmds):
                return cmds
        except (OSError, ValueError, AttributeError):
            pass
    f = inside(root / "README.md", root)
    if f is None:
        return []
    out, fenced = [], False
    for line in f.read_text(encoding="utf-8", errors="replace").splitlines():
        if line.strip().startswith("```"):
            fenced = not fenced
            continue
        s = line.strip()
        if fenced and s.startswith(COMMAND_STARTS):
            out.append(s)
    return out


def _fold_list(folds: Sequence[str]) -> str:
    if set(folds) == set(TASK_ORDER):
        return "all"
    return ",".join(sorted(folds, key=lambda f: (TASK_ORDER.index(f) if f in TASK_ORDER else 9, f)))


def rebuilt_commands(rows: pd.DataFrame) -> list[str]:
    """The sweep commands that make these rows' trials (one per set of methods that share folds,
    policy seeds, env, profile and trials per fold), from the rows alone."""
    groups: dict[tuple, list[str]] = {}
    for (profile, env, method), g in rows.groupby(["profile", "env", "method"], sort=False):
        per = g.groupby(["fold", "policy_seed"])["trial"].max() + 1
        key = (profile, env, _fold_list(sorted(set(g["fold"]))),
               ",".join(map(str, sorted(set(int(s) for s in g["policy_seed"])))), int(per.max()))
        groups.setdefault(key, []).append(str(method))
    out = []
    for (profile, env, folds, seeds, n), methods in groups.items():
        args = [f"method={','.join(methods)}", f"fold={folds}"]
        if seeds != "0":
            args.append(f"policy_seed={seeds}")
        if profile != "unknown":
            args.append(f"profile={profile}")
        if env != "sim":
            args.append(f"env={env}")
        args.append(f"trials={n}")
        out.append(" ".join([SWEEP, *args]))
    return out


@dataclass
class Commands:
    exact: list[tuple[str, str]]      # (command, where it was found)
    rebuilt: list[str]

    @property
    def best(self) -> list[str]:
        return [c for c, _ in self.exact] or self.rebuilt


def commands(sources: Sequence[Source], trials: pd.DataFrame) -> Commands:
    exact = []
    for s in sources:
        if not s.is_folder:
            continue
        exact += [(c, f"{s.path}/.hydra ({when})") for c, when in hydra_commands(s.path)]
        exact += [(c, str(s.path)) for c in folder_commands(s.path)]
    folders = {str(s.path) for s in sources if s.is_folder}
    mine = trials[trials["source"].astype(str).isin(folders)] if "source" in trials.columns else trials
    return Commands(exact, rebuilt_commands(mine if len(mine) else trials))


# --- records' provenance -------------------------------------------------------------------------
def record_provenance(records: Sequence[tuple[Path, dict]]) -> list[dict]:
    """The ``provenance`` and ``trial`` metadata of one record per (source, method, fold, policy
    seed, env) cell: [{"cell": ..., "provenance": {...}}]."""
    from ssr.records import RecordError, read_trial_metadata

    seen, out = set(), []
    for path, row in records:
        cell = (str(row.get("source")), row.get("method"), row.get("fold"), row.get("policy_seed"),
                row.get("env"))
        if cell in seen:
            continue
        seen.add(cell)
        try:
            md = read_trial_metadata(path)
        except (RecordError, OSError):
            continue
        prov = md.get("provenance") or {}
        if isinstance(prov, dict) and prov:
            out.append({"cell": cell[1:], "profile": str(row.get("profile") or ""), "file": path,
                        "provenance": prov})
    return out


# --- checkpoints ------------------------------------------------------------------------------
@dataclass
class Checkpoint:
    name: str                 # file stem: spotq-row-s0
    profile: str
    sidecar: dict
    pt: Path | None
    curve: Path | None
    used_by: set[str] = field(default_factory=set)
    record_sha: set[str] = field(default_factory=set)   # the sha256 the records name it by
    file_sha: str | None = None

    @property
    def sha256(self) -> str:
        return str(self.sidecar.get("sha256") or "")

    @property
    def kind(self) -> str:
        return str(self.sidecar.get("kind") or self.sidecar.get("method") or "")


def sidecars(root: Path, profile: str) -> dict[str, Checkpoint]:
    """{stem: Checkpoint} of the JSON sidecars with a sha256 in ``root/profile/``."""
    folder = root / profile
    out = {}
    if not folder.is_dir():
        return out
    for f in sorted(folder.glob("*.json")):
        if inside(f, root) is None or f.name.endswith(".curve.json"):
            continue
        try:
            side = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if not isinstance(side, dict) or not isinstance(side.get("sha256"), str):
            continue
        stem = f.name[:-len(".json")]
        out[stem] = Checkpoint(stem, profile, side, inside(folder / f"{stem}.pt", root),
                               inside(folder / f"{stem}.curve.png", root))
    return out


def checkpoint_folder(root: Path, profile: str, provs: Sequence[dict]) -> str:
    """The folder under ``root`` that holds the checkpoints ``profile``'s trials used: the profile's
    own (``ssr.core.config.checkpoint_folder_of``), or its name's folder (where a profile's models were
    before its yaml pointed elsewhere, e.g. results/cpu's v2 policies in checkpoints/cpu), whichever
    holds a checkpoint whose sha256 a record names; the profile's own when no record says."""
    from ssr.core.config import checkpoint_folder_of

    named = {sha for p in provs if p.get("profile", profile) == profile
             for sha in (p["provenance"].get("checkpoints") or {}).values() if isinstance(sha, str)}
    candidates = list(dict.fromkeys([checkpoint_folder_of(profile), profile]))
    for folder in candidates:
        if named & {ck.sha256 for ck in sidecars(root, folder).values()}:
            return folder
    return candidates[0]


def uses(method: str, fold: str, seed: int, side: dict) -> bool:
    """Whether the built-in ``method`` loads the checkpoint of ``side`` (its sidecar) on ``fold``
    with policy seed ``seed``: spot_q the fold's SPOT-Q policy, ssr_ccd / ssr_l2cd the three other
    tasks' SPOT-Q policies (leave-one-out), ssr_*_ft those fine-tuned on the fold, transporter
    the fold's TransporterNet. Other methods: none known (their records' provenance names theirs)."""
    if int(side.get("seed", -1)) != int(seed):
        return False
    kind = side.get("kind") or side.get("method")
    if method == "spot_q":
        return kind == "spotq" and side.get("task") == fold
    if method in ("ssr_ccd", "ssr_l2cd"):
        return kind == "spotq" and side.get("task") not in (None, fold)
    if method in ("ssr_ccd_ft", "ssr_l2cd_ft"):
        return kind == "spotq-finetune" and side.get("fold") == fold and side.get("train", "all") == "all"
    if method == "transporter":
        return kind == "transporter" and side.get("fold") == fold
    return False


def used_checkpoints(trials: pd.DataFrame, root: Path, provs: Sequence[dict]
                     ) -> tuple[list[Checkpoint], list[str]]:
    """(the checkpoints the rows' methods used, problems), their files' sha256 checked."""
    from ssr.core.provenance import sha256_file

    problems: list[str] = []
    by_profile = {p: sidecars(root, checkpoint_folder(root, p, provs))
                  for p in sorted(set(trials["profile"].astype(str)))}
    used: dict[tuple[str, str], Checkpoint] = {}
    cells = trials[["profile", "method", "fold", "policy_seed"]].drop_duplicates()
    for profile, method, fold, seed in cells.itertuples(index=False):
        for stem, ck in by_profile.get(str(profile), {}).items():
            if uses(str(method), str(fold), int(seed), ck.sidecar):
                ck.used_by.add(str(method))
                used[(str(profile), stem)] = ck
    for p in provs:
        method, fold, seed, _env = p["cell"]
        profile = p.get("profile", "")
        for name, sha in (p["provenance"].get("checkpoints") or {}).items():
            if not isinstance(sha, str):
                continue
            hits = [ck for prof, cks in by_profile.items() for ck in cks.values()
                    if ck.sha256 == sha and (not profile or prof == profile)]
            for ck in hits:
                ck.used_by.add(str(method))
                ck.record_sha.add(sha)
                used[(ck.profile, ck.name)] = ck
            if not hits:
                named = [ck for cks in by_profile.values() for stem, ck in cks.items()
                         if stem == f"{name}-s{seed}"]
                for ck in named:
                    ck.record_sha.add(sha)
                    used[(ck.profile, ck.name)] = ck
                now = f" (its sidecar now says {named[0].sha256[:12]}...)" if named else ""
                problems.append(f"the {method} {fold} s{seed} records used {name} sha256 {sha[:12]}..., "
                                f"which no checkpoint in {root} has{now}")
    out = sorted(used.values(), key=lambda c: (c.profile, c.kind, c.name))
    for ck in out:
        if ck.pt is not None:
            ck.file_sha = sha256_file(ck.pt)
            if ck.file_sha != ck.sha256:
                problems.append(f"{ck.pt}: its sha256 {ck.file_sha[:12]}... is not its sidecar's "
                                f"{ck.sha256[:12]}...")
    return out, problems


# --- learning curves ---------------------------------------------------------------------------
def _loss_figure(cks: Sequence[Checkpoint], kind: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folds = sorted({str(c.sidecar.get("fold")) for c in cks},
                   key=lambda f: TASK_ORDER.index(f) if f in TASK_ORDER else 9)
    fig, axes = plt.subplots(1, len(folds), figsize=(3.2 * len(folds), 2.6), squeeze=False)
    for ax, fold in zip(axes[0], folds):
        for c in (c for c in cks if str(c.sidecar.get("fold")) == fold):
            s = c.sidecar
            if kind == "transporter":
                ys = [float(v) for v in s.get("loss_curve") or []]
                steps = int(s.get("train_steps") or len(ys))
                xs = [steps * (i + 1) / len(ys) for i in range(len(ys))]
                ax.plot(xs, ys, label=f"s{s.get('seed')}")
            else:
                snaps = [d for d in s.get("snapshots") or [] if isinstance(d, dict)]
                xs = [d.get("step") for d in snaps]
                line, = ax.plot(xs, [d.get("mean_loss") for d in snaps],
                                label=f"{s.get('task')} s{s.get('seed')}")
                if s.get("kept_step") in xs:
                    k = xs.index(s.get("kept_step"))
                    ax.plot([xs[k]], [snaps[k].get("mean_loss")], "o", color=line.get_color())
        ax.set_title(f"fold {fold}", fontsize=9)
        ax.set_xlabel("training steps", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    axes[0][0].set_ylabel("training loss" if kind == "transporter" else "mean loss (dots: kept)",
                          fontsize=8)
    fig.tight_layout()
    return fig


def curves(cks: Sequence[Checkpoint], assets: Assets) -> list[tuple[str, str]]:
    """[(href, caption)]: each used checkpoint's ``.curve.png`` copied in, and one figure per
    profile of the TransporterNets' and the fine-tuned policies' losses (from their sidecars)."""
    import matplotlib.pyplot as plt

    out = []
    for ck in cks:
        if ck.curve is not None:
            s = ck.sidecar
            val = s.get("success_rate")
            extra = (f": kept {s.get('selected')}, validation success {float(val):.2f}"
                     f" (n={s.get('success_rate_n')})") if isinstance(val, (int, float)) else ""
            out.append((assets.add(ck.curve, Path("curves") / ck.profile / ck.curve.name),
                        f"{ck.name}{extra}; used by {', '.join(sorted(ck.used_by))}"))
    for kind, key, title in (("transporter", "loss_curve", "TransporterNet training loss"),
                             ("spotq-finetune", "snapshots", "fine-tuning loss")):
        for profile in sorted({c.profile for c in cks}):
            group = [c for c in cks if c.kind == kind and c.profile == profile and c.curve is None
                     and c.sidecar.get(key)]
            if not group:
                continue
            fig = _loss_figure(group, kind)
            rel = Path("curves") / profile / f"{kind}-losses.png"
            (assets.out / rel).parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(assets.out / rel, dpi=90)
            plt.close(fig)
            used = sorted({m for c in group for m in c.used_by})
            out.append((href(rel), f"{title}, {profile}: {len(group)} checkpoints "
                        f"(from their sidecars); used by {', '.join(used)}"))
    return out


# --- HTML ---------------------------------------------------------------------------------------
def _e(v: object) -> str:
    return html.escape(str(v))


def _para(text: str) -> str:
    return f"<p>{_e(text[:1].upper() + text[1:])}</p>"


def _code_block(lines: Sequence[str]) -> str:
    return "<pre><code>" + "\n".join(_e(c) for c in lines) + "</code></pre>"


def environment_html(provs: Sequence[dict], n_trials: int, index_only: bool = False) -> str:
    rows_say = ("The rows of an index carry no commit or package versions; " if index_only else "")
    if not provs:
        return _para(f"{rows_say}no record here carries provenance metadata, so the commit and "
                     "package versions of the runs are not known from these folders.")
    groups: dict[str, dict] = {}
    for p in provs:
        pv = p["provenance"]
        key = json.dumps([pv.get("git_commit"), pv.get("python"), pv.get("platform"),
                          pv.get("packages")], sort_keys=True, default=str)
        g = groups.setdefault(key, {"prov": pv, "cells": []})
        method, fold, seed, env = p["cell"]
        g["cells"].append(f"{method} {fold} s{seed}" + ("" if env in (None, "sim") else f" {env}"))
    rows = []
    for g in groups.values():
        pv = g["prov"]
        pk = pv.get("packages") or {}
        pkgs = ", ".join(f"{_e(k)} {_e(v)}" for k, v in pk.items()) if isinstance(pk, dict) else _e(pk)
        rows.append(f"<tr><td><code>{_e(pv.get('git_commit', '?'))}</code></td><td>"
                    f"{_e(pv.get('python', '?'))}</td><td>{pkgs}</td><td>{_e(pv.get('platform', ''))}"
                    f"</td><td>{_e(', '.join(g['cells']))}</td></tr>")
    return (_para(f"{rows_say}these come from the provenance metadata of {len(provs)} record(s) "
                  f"(one per method, fold, seed and env that has a record here; {n_trials} trials "
                  "in all).")
            + '<div class="scroll"><table class="prov" id="prov-env"><thead><tr><th>Commit</th>'
            "<th>Python</th><th>Packages</th><th>Platform</th><th>Records of</th></tr></thead><tbody>"
            + "".join(rows) + "</tbody></table></div>")


def checkpoints_html(cks: Sequence[Checkpoint], root: Path, profiles: Sequence[str]) -> str:
    if not cks:
        where = ", ".join(str(root / p) for p in profiles)
        return (f"<p>No checkpoint of these methods found in {_e(where)} (pass --checkpoints DIR "
                "for another folder); methods without learned parts use none.</p>")
    rows = []
    for ck in cks:
        s = ck.sidecar
        task = s.get("task", "")
        task = f"{task} &rarr; {_e(s['fold'])}" if s.get("fold") and s.get("fold") != task and task \
            else _e(s.get("fold") or task)
        if ck.pt is None:
            fcheck = '<span class="bad" title="no .pt beside the sidecar">file missing</span>'
        elif ck.file_sha == ck.sha256:
            fcheck = '<span class="ok" title="the file\'s sha256 is its sidecar\'s">file ok</span>'
        else:
            fcheck = (f'<span class="bad" title="the file\'s sha256 is {_e(ck.file_sha)}">file '
                      "differs</span>")
        if not ck.record_sha:
            rcheck = '<span class="none" title="no record here names this checkpoint">no record names it</span>'
        elif ck.record_sha == {ck.sha256}:
            rcheck = '<span class="ok" title="the records\' provenance names this sha256">records ok</span>'
        else:
            rcheck = (f'<span class="bad" title="the records name {_e(", ".join(sorted(ck.record_sha)))}">'
                      "records used another file</span>")
        cmd = s.get("make_cmd")
        made = f"<code>{_e(cmd)}</code>" if cmd else '<span class="none">not recorded</span>'
        commit = str(s.get("commit", "?"))
        rows.append(f'<tr><td title="{_e(ck.kind)}">{_e(ck.profile)}/{_e(ck.name)}</td><td>{task}</td>'
                    f"<td>{_e(s.get('seed', ''))}</td><td class=\"wrap\">{_e(', '.join(sorted(ck.used_by)))}</td>"
                    f'<td class="sha"><code class="sha">{_e(ck.sha256)}</code><br>{fcheck} · {rcheck}</td>'
                    f'<td><code title="{_e(commit)}">{_e(commit[:12])}{"+dirty" if commit.endswith("+dirty") else ""}'
                    f"</code></td><td>{made}</td></tr>")
    return ('<div class="scroll"><table class="prov nowrap" id="prov-checkpoints"><thead><tr><th>Checkpoint'
            "</th><th>Task</th><th>Seed</th><th>Used by</th><th>sha256 (sidecar), checked against the "
            "file and the records</th><th>Commit</th><th>Made by</th></tr></thead><tbody>" + "".join(rows)
            + "</tbody></table></div>")


def commands_html(cmds: Commands, cks: Sequence[Checkpoint], report_cmd: str) -> str:
    parts = []
    if cmds.exact:
        wheres = sorted({w for _, w in cmds.exact})
        parts.append(f"<p>The sweeps, as recorded in {_e(', '.join(wheres))}:</p>"
                     + _code_block([c for c, _ in cmds.exact]))
    else:
        parts.append("<p>The sweeps: the runs folder keeps no command line (no .hydra/, "
                     "provenance.json or README.md with one), so these are rebuilt from the rows: "
                     "the same methods, folds, policy seeds, env, profile and trials per fold.</p>"
                     + _code_block(cmds.rebuilt))
    made = {}
    for ck in cks:
        cmd = ck.sidecar.get("make_cmd")
        if cmd:
            made.setdefault(cmd, 0)
            made[cmd] += 1
    if made:
        parts.append(f"<p>The checkpoints ({len(made)} distinct commands, from their sidecars):</p>"
                     + _code_block(sorted(made)))
    parts.append("<p>This report:</p>" + _code_block([report_cmd]))
    return "".join(parts)


def provenance_html(sources: Sequence[Source], trials: pd.DataFrame, cmds: Commands,
                    provs: Sequence[dict], cks: Sequence[Checkpoint], problems: Sequence[str],
                    ckpt_root: Path, report_cmd: str) -> str:
    from ssr.core.provenance import sha256_file

    src_rows = []
    kinds = {"sweep": "sweep records", "index": "index.jsonl only", "examples": "example records",
             "table": "--trials table"}
    for s in sources:
        idx = inside(s.path / "index.jsonl", s.path) if s.is_folder else None
        sha = f'<code class="sha">{_e(sha256_file(idx))}</code>' if idx is not None else ""
        rec = (f"{s.n_records}" if s.kind in ("sweep", "examples") else "0") + \
            (f" (+{len(s.examples)} examples)" if s.examples and s.kind != "examples" else "")
        src_rows.append(f"<tr><td>{_e(s.path)}</td><td>{kinds[s.kind]}</td><td>{s.n_rows}</td>"
                        f"<td>{rec}</td><td>{sha}</td></tr>")
    probs = "".join(f'<p class="warn">checkpoint: {_e(p)}</p>' for p in problems)
    return (f"{probs}<h3>Inputs</h3>"
            '<div class="scroll"><table class="prov" id="prov-inputs"><thead><tr><th>Folder or '
            "file</th><th>Holds</th><th>Trials</th><th>Records</th><th>index.jsonl sha256</th></tr>"
            f"</thead><tbody>{''.join(src_rows)}</tbody></table></div>"
            f"<h3>Command lines</h3>{commands_html(cmds, cks, report_cmd)}"
            f"<h3>Code and packages</h3>"
            f"{environment_html(provs, len(trials), any(s.kind == 'index' for s in sources))}"
            f"<h3>Checkpoints ({len(cks)})</h3>"
            f"{checkpoints_html(cks, ckpt_root, sorted(set(trials['profile'].astype(str))))}")
