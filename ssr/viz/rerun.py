"""Trial records in Rerun, with the Fig. 5 rematch view; trial videos.

    python -m ssr.view PATH [PATH ...] [--method M] [--fold F] [--env E] [--seed K] [--trial N]
                       [--failed | --succeeded] [--save OUT.rrd | --video OUT.mp4|DIR | --png OUT.png --step K]

PATH: trial ``.mcap`` records or folders searched recursively for them (a sweep's ``OUT``, laid
out as :class:`ssr.records.RunLayout` says, or any folder of records). The filters keep the
matching trials (``--seed``: the policy seed, from a ``s<k>`` folder or a ``policy_seed`` field;
``--failed``: not successful, unfinished trials included). Without
``--save``/``--video`` a viewer is spawned (:func:`viewer_executable`: the ``rerun`` beside the
interpreter, else PATH's); ``--save`` writes an .rrd headless; ``--video`` writes
an mp4 per trial and ``--png`` one step's frame of one trial (:mod:`ssr.viz.video`). A missing path,
a non-MCAP file, no match, no viewer installed or no display is one line on stderr and exit status 2.

Each trial is logged under ``P = /<method>/<fold>[/<env>][/s<k>]/trial_NNN`` on the sequence
timeline ``step`` (image coordinates, see :mod:`ssr.viz.fig5`):

- ``P/fig5``: the chosen pair's demo frame (``demo/image``) and the live frame (``live``,
  translated to x = px + gap, ``live/image``) in one 2D space; ``a_d`` and ``a_l`` rr.Points2D;
  ``match`` rr.Arrows2D a_d -> a_l (green); ``rematch`` rr.Arrows2D a_l -> a_rematch (blue);
  ``ccd`` rr.LineStrips2D a_d -> a_rematch, a ring when the CCD is 0; ``caption`` labels under
  the frames: the CCD in metres, and the pair with its score; ``frame`` rr.Boxes2D around both;
- ``P/pairs/<k>``: the same for every pair k, the grid beneath (rejected pairs' arrows yellow
  and pink as in the paper's Fig. 5, the chosen one's green and blue), each labelled with its
  score: CCD, L2CD and rank;
- ``P/live/{color,candidates,points,action}``, ``P/height/{depth,action}``: the live frame with
  each pair's a_l and the executed action (a point and the jaw line along the gripper yaw);
- ``P/world/<id>``: rr.Boxes3D of the blocks and the gripper from ``/scene``;
- ``P/metrics/{progress,ccd,l2cd}`` rr.Scalars, ``P/log`` rr.TextLog, ``P/metadata`` (markdown).

The blueprint has one tab per trial. Live view (a sweep's ``view=live``, like LeRobot's
``--display_data``): :func:`live_logger` returns a :class:`ssr.records.TrialWriter` observer that
streams each trial to a spawned (or given) viewer; :func:`live_view` registers one for every
TrialWriter of the process.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ssr import records as record
from ssr.core.geometry import resolution
from ssr.records import NOMINAL_ENV, RecordError, RunLayout, TrialRecord, read_trial, read_trial_summary, to_jsonable
from ssr.viz.fig5 import Layout, PairMarks, action_jaw, bowed, decision_marks, steps, world_value
from ssr.viz.palette import A_D_RGB, ACTION_RGB, CHOSEN_RGB, FRAME_RGB, MATCH_RGB, NORMAL_RGB, POINTS_RGB, REMATCH_RGB

APP_ID = "ssr_view"


class ViewError(ValueError):
    """Bad input to the viewer (missing path, not an MCAP file, nothing matches)."""


# ------------------------------------------------------------------------------ finding records


def _is_mcap(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(record.MAGIC)) == record.MAGIC


def find_records(paths: Sequence[str | Path]) -> list[Path]:
    """The trial records named by ``paths`` (files, or folders searched recursively for *.mcap),
    in order, without repeats. Raises ViewError for a missing path, a named file that is not
    MCAP, or a folder without records; non-MCAP *.mcap files inside a folder are skipped with a
    warning."""
    out: list[Path] = []
    if not paths:
        raise ViewError("no trial records given: name .mcap files or folders of them")
    for p in map(Path, paths):
        if not p.exists():
            raise ViewError(f"{p}: no such file or folder")
        if p.is_dir():
            found = sorted(f for f in p.rglob("*.mcap") if f.is_file())
            good = [f for f in found if _is_mcap(f)]
            if len(good) < len(found):
                warnings.warn(f"{p}: skipped {len(found) - len(good)} *.mcap files that are not MCAP", stacklevel=2)
            if not good:
                raise ViewError(f"{p}: no trial records (*.mcap) in this folder or below")
            out += good
        elif not _is_mcap(p):
            raise ViewError(f"{p}: not an MCAP file (no MCAP magic at its start); give trial .mcap records or folders")
        else:
            out.append(p)
    return list(dict.fromkeys(out))


def record_info(path: Path) -> dict:
    """method, fold, env, trial, policy_seed and success (None: unfinished) of a record, from its
    summary (fast) or, for an unfinished file, its metadata."""
    try:
        info = dict(read_trial_summary(path))
    except RecordError:
        rec = read_trial(path, recover=True, images=False)
        info = {**rec.metadata.get("trial", {}), **(rec.summary or {})}
        info["success"] = None if rec.summary is None else rec.summary.get("success")
    if info.get("policy_seed") is None:
        info["policy_seed"] = RunLayout.seed_of(path)
    return info


def select(paths: Sequence[str | Path], method: str | None = None, fold: str | None = None, env: str | None = None,
           seed: int | None = None, trial: int | None = None, failed: bool | None = None) -> list[Path]:
    """The records under ``paths`` that match every filter given (``failed``: True keeps the
    trials that did not succeed, unfinished ones included; False keeps the successes)."""
    files = find_records(paths)
    want = {"method": method, "fold": fold, "env": env, "policy_seed": seed, "trial": trial}
    out, others = [], 0   # others: records that match every filter but --failed / --succeeded
    for f in files:
        info = record_info(f)
        if info.get("env") is None:
            info["env"] = NOMINAL_ENV
        if any(v is not None and str(info.get(k)) != str(v) for k, v in want.items()):
            continue
        others += 1
        if failed is not None and (info.get("success") is not True) != failed:
            continue
        out.append(f)
    if not out:
        given = [f"--{k.replace('policy_', '')} {v}" for k, v in want.items() if v is not None]
        outcome = {True: "--failed", False: "--succeeded", None: None}[failed]
        why = ""
        if outcome is not None:
            given.append(outcome)
            if others:
                why = f" (without {outcome}: {others} match, all {'successes' if failed else 'failed or unfinished'})"
        raise ViewError(f"none of the {len(files)} trial records under {' '.join(map(str, paths))} match "
                        f"{' '.join(given)}{why}")
    return out


def load(paths: Sequence[str | Path]) -> list[TrialRecord]:
    """Read each trial; a truncated/corrupt file is recovered (its complete chunks) with a warning."""
    out = []
    for p in paths:
        try:
            out.append(read_trial(p))
        except RecordError as e:
            rec = read_trial(p, recover=True)
            warnings.warn(f"{e}\nshowing the {rec.n_messages} messages it holds", stacklevel=2)
            out.append(rec)
    return out


def _safe(part: Any) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(part)) or "_"


def trial_prefix(trial: TrialRecord) -> str:
    """``/<method>/<fold>[/<env>][/s<k>]/trial_NNN`` from the record's metadata and path."""
    meta = {**trial.metadata.get("trial", {}), **(trial.summary or {})}
    parts = [meta.get("method") or "unknown", meta.get("fold") or meta.get("task") or "unknown"]
    if meta.get("env") not in (None, NOMINAL_ENV):
        parts.append(meta["env"])
    seed = meta.get("policy_seed", RunLayout.seed_of(trial.path))
    if seed is not None:
        parts.append(f"s{seed}")
    t = meta.get("trial")
    parts.append(f"trial_{t:03d}" if isinstance(t, int) and not isinstance(t, bool) else trial.path.stem)
    return "/" + "/".join(_safe(p) for p in parts)


def prefixes(trials: Sequence[TrialRecord]) -> list[str]:
    """:func:`trial_prefix` of each trial; a repeated one gets ``_<file index>`` appended."""
    base = [trial_prefix(t) for t in trials]
    return [p if base.count(p) == 1 else f"{p}_{i}" for i, p in enumerate(base)]


# ------------------------------------------------------------------------------ logging


def _pairs_with_demos(decision: Mapping, demos: Mapping[int, np.ndarray] | None) -> list[dict]:
    pairs = [dict(p) for p in decision.get("pairs") or []]
    for k, p in enumerate(pairs):
        if p.get("demo_color") is None and demos is not None:
            p["demo_color"] = demos.get(k)
    return pairs


class TrialLogger:
    """Logs one trial under ``prefix`` to a Rerun stream, call by call, offline (from a record)
    and live (from a TrialWriter) alike. n_rotations: for the jaw line of the action (None: a
    point only); block_px: its length in pixels."""

    def __init__(self, rec: rr.RecordingStream, prefix: str, n_rotations: int | None = None,
                 block_size_m: float | None = None):
        self.rec, self.p = rec, prefix
        self.n_rotations, self.block_size_m = n_rotations, block_size_m
        self.color: dict[int, np.ndarray] = {}
        self.layout: Layout | None = None
        self.n_pairs = 0
        self.last_step = -1

    def _radius(self) -> float:
        return max(0.4, (self.layout.px if self.layout else 64) / 80)

    def _at(self, step: int) -> None:
        self.rec.set_time("step", sequence=int(step))
        self.last_step = max(self.last_step, int(step))

    def metadata(self, text: str) -> None:
        self.rec.log(f"{self.p}/metadata", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def observation(self, step: int, color: np.ndarray, height: np.ndarray | None) -> None:
        self._at(step)
        self.color = {int(step): color}
        if self.layout is None or self.layout.px != color.shape[1]:
            self.layout = Layout.for_px(color.shape[1])
        self.rec.log(f"{self.p}/live/color", rr.Image(color))
        if height is not None:
            self.rec.log(f"{self.p}/height/depth", rr.DepthImage(height, meter=1.0, colormap="viridis"))

    def _marks(self, base: str, m: PairMarks, demo: np.ndarray | None, live: np.ndarray | None, caption: str,
               big: bool = True) -> None:
        """One pair's demo | live space under ``base`` (module docstring); ``big``: arrow labels shown."""
        rec, r, lay = self.rec, self._radius(), self.layout
        rec.log(f"{base}/demo/image", rr.Image(demo) if demo is not None else rr.Clear(recursive=False))
        rec.log(f"{base}/live", rr.Transform3D(translation=[float(lay.live_x0), 0.0, 0.0]))
        rec.log(f"{base}/live/image", rr.Image(live) if live is not None else rr.Clear(recursive=False))
        w, h = lay.size
        rec.log(f"{base}/frame", rr.Boxes2D(mins=[[-0.5, -0.5]], sizes=[[w + 1.0, h + 1.0]],
                                            colors=[FRAME_RGB[m.chosen]], radii=r / 2))
        ccd = m.ccd_text if m.rematch is not None else "no rematch (L2CD)"
        at, text = (([[lay.px / 2, -0.06 * h], [lay.live_x0 + lay.px / 2, -0.06 * h]], [ccd, caption]) if big
                    else ([[w / 2, -0.08 * h]], [caption]))
        rec.log(f"{base}/caption", rr.Points2D(at, radii=0.01, labels=text,
                                               colors=[REMATCH_RGB[m.chosen], FRAME_RGB[m.chosen]][-len(at):]))
        rec.log(f"{base}/a_d", rr.Points2D([m.a_d], colors=[A_D_RGB], radii=1.5 * r, labels=["a_d"]))
        rec.log(f"{base}/a_l", rr.Points2D([m.a_l], colors=[MATCH_RGB[m.chosen]], radii=1.5 * r, labels=["a_l"]))
        self._arrow(f"{base}/match", m.match, MATCH_RGB[m.chosen], "match", big)
        if m.rematch is None:
            self._arrow(f"{base}/rematch", None, None, "", big)
            rec.log(f"{base}/ccd", rr.Clear(recursive=False))
            return
        self._arrow(f"{base}/rematch", m.rematch, REMATCH_RGB[m.chosen], "rematch", big)
        strip = m.ccd_ring if m.ccd_ring is not None else m.ccd_segment
        rec.log(f"{base}/ccd", rr.LineStrips2D([strip], colors=[REMATCH_RGB[m.chosen]], radii=r / 2,
                                               labels=[m.ccd_text], show_labels=False))

    def _arrow(self, path: str, arrow: tuple[np.ndarray, np.ndarray] | None, colour, label: str, big: bool) -> None:
        """A bowed arrow (``ssr.viz.fig5.bowed``, as the videos draw it: the match and rematch
        arrows bend to opposite sides, so they stay apart when the CCD is small): the curve
        (``path``), its head (``path/head``) and its label at the curve's middle (``path/label``);
        ``arrow`` None clears them."""
        rec, r = self.rec, self._radius()
        if arrow is None:
            rec.log(path, rr.Clear(recursive=True))
            return
        pts = bowed(arrow[0], arrow[0] + arrow[1])
        rec.log(path, rr.LineStrips2D([pts], colors=[colour], radii=r))
        rec.log(f"{path}/head", rr.Arrows2D(origins=[pts[-3]], vectors=[pts[-1] - pts[-3]], colors=[colour], radii=r))
        if big:   # the label beyond the curve's middle, on its outer side: opposite arrows' labels part
            mid, chord = pts[len(pts) // 2], pts[-1] - pts[0]
            out = np.array([chord[1], -chord[0]]) * 0.12
            rec.log(f"{path}/label", rr.Points2D([mid + out], radii=0.01, labels=[label], colors=[colour]))
        else:
            rec.log(f"{path}/label", rr.Clear(recursive=False))

    def decision(self, step: int, decision: Mapping, demos: Mapping[int, np.ndarray] | None = None) -> None:
        """``decision``: the decision dict; each pair's demo frame from its ``demo_color`` or ``demos[k]``."""
        self._at(step)
        rec, r = self.rec, self._radius()
        pairs = _pairs_with_demos(decision, demos)
        live = self.color.get(int(step))
        if self.layout is None:
            demo0 = next((p["demo_color"] for p in pairs if p.get("demo_color") is not None), None)
            self.layout = Layout.for_px((live if live is not None else demo0).shape[1]) if (
                live is not None or demo0 is not None) else Layout.for_px(64)
        marks = decision_marks({**decision, "pairs": pairs}, self.layout)
        hot = [m.chosen for m in marks]
        if pairs:
            rec.log(f"{self.p}/live/candidates", rr.Points2D(
                [m.a_l - [self.layout.live_x0, 0] for m in marks],
                colors=[CHOSEN_RGB if h else NORMAL_RGB for h in hot],
                radii=[2 * r if h else r for h in hot], labels=[m.label if h else "" for m, h in zip(marks, hot)]))
        else:
            rec.log(f"{self.p}/live/candidates", rr.Clear(recursive=False))
        points = decision.get("points") or []
        if points:
            rec.log(f"{self.p}/live/points", rr.Points2D(
                [[q["px"][1] + 0.5, q["px"][0] + 0.5] for q in points], colors=[POINTS_RGB] * len(points), radii=r,
                labels=[f"{q.get('label') or ''} {q['score']:.3f}".strip() if q.get("score") is not None
                        else str(q.get("label") or "") for q in points]))
        else:
            rec.log(f"{self.p}/live/points", rr.Clear(recursive=False))
        for k in range(max(self.n_pairs, len(pairs))):
            base = f"{self.p}/pairs/{k}"
            if k >= len(pairs):
                rec.log(base, rr.Clear(recursive=True))
                continue
            m = marks[k]
            self._marks(base, m, pairs[k].get("demo_color"), live,
                        f"{m.label}: {m.score_text}{' (chosen)' if m.chosen else ''}", big=False)
        self.n_pairs = max(self.n_pairs, len(pairs))
        c = next((k for k, h in enumerate(hot) if h), None)
        if c is None:
            rec.log(f"{self.p}/fig5", rr.Clear(recursive=True))
        else:
            m = marks[c]
            self._marks(f"{self.p}/fig5", m, pairs[c].get("demo_color"), live, f"chosen {m.label}: {m.score_text}")
            if m.ccd_m is not None:
                rec.log(f"{self.p}/metrics/ccd", rr.Scalars(m.ccd_m))
            if m.l2cd is not None:
                rec.log(f"{self.p}/metrics/l2cd", rr.Scalars(m.l2cd))
        rest = {k: v for k, v in to_jsonable(dict(decision)).items() if k not in ("pairs", "points", "step")}
        head = f"chosen {marks[c].label} {marks[c].score_text}" if c is not None else f"{len(points)} scored points"
        rec.log(f"{self.p}/log", rr.TextLog(f"step {step} decision: {head}; {json.dumps(rest)[:400]}",
                                            level=rr.TextLogLevel.DEBUG))

    def step(self, step: int, rec_step: Mapping) -> None:
        self._at(step)
        rec = self.rec
        action = rec_step.get("action")
        for view in ("live", "height"):
            if isinstance(action, Mapping) and {"row", "col", "rot"} <= set(action):
                length = (self.block_size_m / resolution(self.layout.px)) if self.block_size_m and self.layout else 6.0
                c, jaw = action_jaw(action, self.n_rotations, length)
                label = f"{action.get('primitive', '')} rot {action['rot']}"
                rec.log(f"{self.p}/{view}/action/point",
                        rr.Points2D([c], colors=[ACTION_RGB], radii=2 * self._radius(), labels=[label]))
                rec.log(f"{self.p}/{view}/action/jaw", rr.LineStrips2D([jaw], colors=[ACTION_RGB], radii=self._radius())
                        if jaw is not None else rr.Clear(recursive=False))
            else:
                rec.log(f"{self.p}/{view}/action", rr.Clear(recursive=True))
        progress = rec_step.get("progress_after", rec_step.get("progress_before"))
        if progress is not None:
            rec.log(f"{self.p}/metrics/progress", rr.Scalars(progress))
        text, level = record.step_text(int(step), rec_step)
        level = rr.TextLogLevel.WARN if level == record.Log.WARNING else rr.TextLogLevel.INFO
        rec.log(f"{self.p}/log", rr.TextLog(text, level=level))

    def scene(self, step: int, entities: Mapping[str, Sequence]) -> None:
        """entities: {id: [(pose (7,), size (3,), rgba (4,)), ...]} as logged to /scene."""
        self._at(step)
        for name, boxes in entities.items():
            if not boxes:
                continue
            pose, size, rgba = (np.array([np.asarray(b[i], float) for b in boxes]) for i in range(3))
            self.rec.log(f"{self.p}/world/{_safe(name)}", rr.Boxes3D(
                centers=pose[:, :3], half_sizes=size / 2, quaternions=[rr.Quaternion(xyzw=q) for q in pose[:, 3:]],
                colors=np.round(rgba * 255).astype(np.uint8), fill_mode="solid"))

    def summary(self, summary: Mapping) -> None:
        self._at(self.last_step + 1)
        self.rec.log(f"{self.p}/log", rr.TextLog(f"summary: {json.dumps(to_jsonable(summary))[:600]}",
                                                 level=rr.TextLogLevel.INFO))


def scene_entities(update: Any) -> dict[str, list[tuple]]:
    """A foxglove SceneUpdate -> {entity id: [(pose (7,), size (3,), rgba (4,))]} (its cubes)."""
    out = {}
    for e in update.entities:
        out[e.id] = [(np.array([c.pose.position.x, c.pose.position.y, c.pose.position.z, c.pose.orientation.x,
                                c.pose.orientation.y, c.pose.orientation.z, c.pose.orientation.w]),
                      np.array([c.size.x, c.size.y, c.size.z]), np.array([c.color.r, c.color.g, c.color.b, c.color.a]))
                     for c in e.cubes]
    return out


def _metadata_markdown(trial: TrialRecord) -> str:
    lines = [f"# {trial.path.name}", "", f"complete: **{trial.complete}**, messages: {trial.n_messages}"]
    if trial.error:
        lines += ["", f"> {trial.error}"]
    for title, body in [("summary", trial.summary), *trial.metadata.items()]:
        lines += ["", f"## {title}", "", "```json", json.dumps(body, indent=2), "```"]
    return "\n".join(lines)


def _logger(rec: rr.RecordingStream, trial: TrialRecord, prefix: str) -> TrialLogger:
    return TrialLogger(rec, prefix, world_value(trial, "n_rotations"), world_value(trial, "block_size_m"))


def log_trial(rec: rr.RecordingStream, trial: TrialRecord, prefix: str) -> None:
    """Log one trial under ``prefix`` on the ``step`` timeline (module docstring)."""
    lg = _logger(rec, trial, prefix)
    lg.metadata(_metadata_markdown(trial))
    color, height = trial.images.get("/live/color", {}), trial.images.get("/live/depth", {})
    scene = trial.annotations.get("/scene", {})
    views = {v.step: v for v in steps(trial)}
    for s in sorted(set(color) | set(views) | set(scene)):
        if s in color:
            lg.observation(s, color[s], height.get(s))
        if s in scene:
            lg.scene(s, scene_entities(scene[s]))
        v = views.get(s)
        if v is not None and v.decision is not None:
            lg.decision(s, v.decision, v.demos)
        if v is not None and v.record is not None:
            lg.step(s, v.record)
    if trial.summary is not None:
        lg.summary(trial.summary)


def _has_scene(trial: TrialRecord) -> bool:
    return bool(trial.annotations.get("/scene"))


def trial_tab(prefix: str, n_pairs: int, scene: bool = True) -> rrb.Container:
    """One trial: the Fig. 5 view beside the live colour and height (and the 3D world), the grid
    of pairs beneath, then the metrics, log and metadata."""
    top = [rrb.Spatial2DView(origin=f"{prefix}/fig5", name="Fig. 5: demo | live, chosen pair"),
           rrb.Vertical(rrb.Spatial2DView(origin=f"{prefix}/live", name="live colour, action"),
                        rrb.Spatial2DView(origin=f"{prefix}/height", name="live height, action"))]
    if scene:   # the eye framed on the 0.448 m workspace (centred on the robot frame's origin), from the front
        top.append(rrb.Spatial3DView(origin=f"{prefix}/world", name="world",
                                     eye_controls=rrb.EyeControls3D(position=[0.0, -0.75, 0.55],
                                                                    look_target=[0.0, 0.0, 0.03],
                                                                    eye_up=[0.0, 0.0, 1.0])))
    rows: list[Any] = [rrb.Horizontal(*top, column_shares=[2.0, 1.0, 1.2][:len(top)])]
    if n_pairs:
        rows.append(rrb.Grid(*[rrb.Spatial2DView(origin=f"{prefix}/pairs/{k}", name=f"pair {k}")
                               for k in range(n_pairs)], grid_columns=min(3, n_pairs)))
    rows.append(rrb.Horizontal(rrb.TimeSeriesView(origin=f"{prefix}/metrics", name="progress, CCD, L2CD"),
                               rrb.Tabs(rrb.TextLogView(origin=f"{prefix}/log", name="log"),
                                        rrb.TextDocumentView(origin=f"{prefix}/metadata", name="metadata"))))
    shares = [3.0, 2.0 + 1.0 * (n_pairs > 3), 1.2] if n_pairs else [3.0, 1.2]
    return rrb.Vertical(*rows, row_shares=shares, name=prefix.strip("/"))


def blueprint(trials: Sequence[tuple[str, int] | tuple[str, int, bool]]) -> rrb.Blueprint:
    """One tab per trial: ``trials`` holds (prefix, number of pairs[, has a 3D scene])."""
    tabs = [trial_tab(*t) for t in trials]
    return rrb.Blueprint(rrb.Tabs(*tabs, name="trials"), collapse_panels=True)


def _prepare(paths: Sequence[str | Path]) -> tuple[list[TrialRecord], list[str], rrb.Blueprint]:
    trials = load(find_records(paths))
    pre = prefixes(trials)
    n_pairs = [max((len(d.get("pairs") or []) for d in t.decisions), default=0) for t in trials]
    return trials, pre, blueprint([(p, n, _has_scene(t)) for p, n, t in zip(pre, n_pairs, trials)])


def convert(paths: Sequence[str | Path], rrd_path: str | Path) -> Path:
    """Write the trials in ``paths`` (files or folders) to ``rrd_path`` with the blueprint,
    headless. Nothing is written when a path is bad (ViewError). Returns the path."""
    trials, pre, bp = _prepare(paths)
    Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)   # --save runs/x.rrd on a fresh clone: no runs/ yet
    rec = rr.RecordingStream(APP_ID)
    rec.save(rrd_path, default_blueprint=bp)
    try:
        for p, t in zip(pre, trials):
            log_trial(rec, t, p)
        rec.flush()
    finally:
        rec.disconnect()
    return Path(rrd_path)


# ------------------------------------------------------------------------------ the viewer


def viewer_executable() -> str | None:
    """The Rerun viewer to spawn: the ``rerun`` beside this interpreter (``.venv/bin/rerun`` when
    run as ``.venv/bin/python -m ssr.view`` without an activated venv), else ``rerun`` on PATH, else
    the binary inside the ``rerun_cli`` package (rerun-sdk's wheel); None when there is none."""
    beside = Path(sys.executable).parent / "rerun"      # not resolved: a venv's python is a symlink
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    on_path = shutil.which("rerun")
    if on_path:
        return on_path
    try:
        import rerun_cli
    except ImportError:
        return None
    bundled = Path(rerun_cli.__file__).parent / "rerun"
    return str(bundled) if bundled.is_file() and os.access(bundled, os.X_OK) else None


def no_viewer_message() -> str:
    """One line: what to install when :func:`viewer_executable` finds nothing."""
    return (f"no Rerun viewer found (no rerun beside {sys.executable}, none on PATH): install it with "
            f"`{sys.executable} -m pip install rerun-sdk=={rr.__version__}`, or write a file with --save OUT.rrd "
            "(or --video OUT.mp4) instead")


VIEWER_PORT = 9876   # rr.spawn's default: a viewer already listening there is joined, not spawned


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _no_display() -> bool:
    """Linux without X11 or Wayland: a spawned viewer would die at once (and the stream hang)."""
    return sys.platform.startswith("linux") and not any(
        os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def spawn_viewer(rec: rr.RecordingStream, blueprint: rrb.Blueprint | None = None) -> None:
    """Spawn (or join) a local viewer found by :func:`viewer_executable` and stream ``rec`` to it;
    ViewError (one line) when no viewer is installed, there is no display to open it on, or it
    does not start."""
    exe = viewer_executable()
    if exe is None:
        raise ViewError(no_viewer_message())
    if _no_display() and not _listening(VIEWER_PORT):
        raise ViewError("no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset): write a "
                        "file with --save OUT.rrd (open it with `rerun OUT.rrd` where there is a screen) or "
                        "--video OUT.mp4")
    try:
        rr.spawn(port=VIEWER_PORT, executable_path=exe, recording=rec, default_blueprint=blueprint)
    except RuntimeError as e:   # the viewer did not start (no display, a port in use, ...)
        first = next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)
        raise ViewError(f"the Rerun viewer {exe} did not start: {first}") from None


# ------------------------------------------------------------------------------ live


class LiveLogger:
    """A :class:`ssr.records.TrialWriter` observer streaming every trial it sees to Rerun: one
    recording per trial (recording id = the record's path), with its one-tab blueprint.

    url: a running viewer's gRPC address (``rerun+http://127.0.0.1:9876/proxy``); None spawns a
    local viewer (or joins the one already listening). save_dir: write ``<save_dir>/<prefix>.rrd``
    files instead of streaming (headless; for tests and clusters)."""

    def __init__(self, url: str | None = None, save_dir: str | Path | None = None, spawn: bool = True):
        self.url, self.save_dir, self.spawn = url, None if save_dir is None else Path(save_dir), spawn
        self.rec: rr.RecordingStream | None = None
        self.lg: TrialLogger | None = None
        self.has_scene = False
        self.saved: list[Path] = []

    def open(self, path: Path, metadata: Mapping[str, Any]) -> None:
        meta = dict(metadata.get("trial", {}))
        trial = TrialRecord(path=Path(path), metadata={"trial": meta, "config": metadata.get("config") or {}})
        prefix = trial_prefix(trial)
        self.rec = rr.RecordingStream(APP_ID, recording_id=str(path))
        bp = blueprint([(prefix, 0, True)])
        if self.save_dir is not None:
            out = self.save_dir / (prefix.strip("/").replace("/", "-") + ".rrd")
            out.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(out, default_blueprint=bp)
            self.saved.append(out)
        elif self.url is not None:
            self.rec.connect_grpc(self.url, default_blueprint=bp)
        elif self.spawn:
            spawn_viewer(self.rec, bp)
        self.lg = _logger(self.rec, trial, prefix)
        self.lg.metadata(_metadata_markdown(trial))

    def log_observation(self, step, color, height) -> None:
        self.lg.observation(step, np.asarray(color), np.asarray(height))

    def log_decision(self, step, decision) -> None:
        n = len(decision.get("pairs") or [])
        if n > self.lg.n_pairs and self.save_dir is None:
            self.rec.send_blueprint(blueprint([(self.lg.p, n, self.has_scene)]))
        self.lg.decision(step, decision)

    def log_step(self, step, rec_step) -> None:
        self.lg.step(step, rec_step)

    def log_scene(self, step, entities) -> None:
        self.has_scene = True
        self.lg.scene(step, entities)

    def log_summary(self, summary) -> None:
        self.lg.summary(summary)

    def close(self, complete: bool) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
        self.rec, self.lg, self.has_scene = None, None, False


def live_logger(url: str | None = None, save_dir: str | Path | None = None, spawn: bool = True) -> LiveLogger:
    """A TrialWriter observer that streams each trial to Rerun as it runs (see LiveLogger).
    Pass it as ``TrialWriter(..., observers=[ssr.viz.rerun.live_logger()])`` or register it for the
    whole process with :func:`live_view`."""
    return LiveLogger(url=url, save_dir=save_dir, spawn=spawn)


@contextlib.contextmanager
def live_view(url: str | None = None, save_dir: str | Path | None = None, spawn: bool = True) -> Iterator[LiveLogger]:
    """``with ssr.viz.rerun.live_view(): ...``: every TrialWriter opened inside (in this process)
    streams to the viewer. Each worker process of a parallel sweep calls it for itself."""
    lg = live_logger(url=url, save_dir=save_dir, spawn=spawn)
    record.OBSERVERS.append(lg)
    try:
        yield lg
    finally:
        record.OBSERVERS.remove(lg)


_STREAM: dict = {}


def stream_trial(mcap_path: str | Path) -> None:
    """The sweep's ``view=live`` hook: log a finished trial record to a Rerun viewer spawned on
    the first call (one viewer per process), under its ``/<method>/<fold>/.../trial_NNN`` path."""
    if "rec" not in _STREAM:
        rec = rr.RecordingStream("see-spot-run-live")
        spawn_viewer(rec)
        _STREAM["rec"] = rec
    trial = load([mcap_path])[0]
    log_trial(_STREAM["rec"], trial, trial_prefix(trial))


# ------------------------------------------------------------------------------ CLI


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ssr.view", description=__doc__.split("\n")[0])
    ap.add_argument("paths", nargs="+", metavar="PATH", help="trial .mcap files or folders of them (recursive)")
    ap.add_argument("--method", help="keep trials of this method (e.g. ssr_ccd)")
    ap.add_argument("--fold", help="keep trials of this fold / test task (e.g. row)")
    ap.add_argument("--env", help="keep trials of this env (sim, shifted, ...)")
    ap.add_argument("--seed", type=int, help="keep trials of this policy seed (a s<K> folder)")
    ap.add_argument("--trial", type=int, help="keep this trial index")
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--failed", action="store_const", const=True, dest="failed", help="keep unsuccessful trials")
    group.add_argument("--succeeded", action="store_const", const=False, dest="failed", help="keep successes")
    out = ap.add_mutually_exclusive_group()
    out.add_argument("--save", metavar="OUT.rrd", help="write an .rrd instead of spawning the viewer")
    out.add_argument("--video", metavar="OUT", help="write OUT.mp4 (one trial) or one mp4 per trial into folder OUT")
    out.add_argument("--png", metavar="OUT.png", help="write the video frame of one step (--step) of one trial")
    ap.add_argument("--step", type=int, default=0, help="the step for --png (default 0)")
    ap.add_argument("--fps", type=float, default=2.0, help="video frames (steps) per second (default 2)")
    args = ap.parse_args(argv)
    bad = (f"--fps {args.fps:g}: give 0.1 to 120 frames (steps) per second" if not 0.1 <= args.fps <= 120 else
           f"--step {args.step}: steps are numbered from 0" if args.step < 0 else None)
    if bad:
        print(f"ssr.view: {bad}", file=sys.stderr)
        return 2
    try:
        files = select(args.paths, args.method, args.fold, args.env, args.seed, args.trial, args.failed)
        if args.video:
            from ssr.viz.video import write_videos
            for p in write_videos(files, args.video, fps=args.fps, roots=args.paths):
                print(p)
            return 0
        if args.png:
            from ssr.viz.video import write_frame_png
            if len(files) != 1:
                raise ViewError(f"--png {args.png}: {len(files)} trials match; narrow it to one")
            print(write_frame_png(files[0], args.png, args.step))
            return 0
        if args.save:
            if Path(args.save).is_dir():
                raise ViewError(f"--save {args.save} is a folder; give a file name, e.g. "
                                f"{Path(args.save) / 'trials.rrd'}")
            print(convert(files, args.save))
            return 0
        trials, pre, bp = _prepare(files)
        rec = rr.RecordingStream(APP_ID)
        spawn_viewer(rec, bp)
    except (ValueError, RecordError) as e:   # ViewError, and bad --video targets
        print(f"ssr.view: {e}", file=sys.stderr)
        return 2
    except OSError as e:   # a read-only or full folder for --save / --video / --png
        print(f"ssr.view: cannot write {e.filename or 'the output'} ({e.strerror or e}); give a path you can write",
              file=sys.stderr)
        return 1
    for p, t in zip(pre, trials):
        log_trial(rec, t, p)
    rec.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
