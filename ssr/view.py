"""Draw trial records in Rerun: ``python -m ssr.view TRIAL.mcap [TRIAL2.mcap ...] [--save OUT.rrd]``.

Each trial file is read with :func:`ssr.record.read_trial` (a truncated or corrupt file is read
with ``recover=True`` and a warning) and logged with the Rerun SDK under ``/trial_<k>/`` (k: the
trial index from the metadata when the files' indices are distinct ints, else the file order):

- ``live/color`` rr.Image (px, px, 3) and ``height`` rr.DepthImage (metres, meter=1.0) per step;
- ``live/candidates`` rr.Points2D: each pair's a_l (chosen highlighted); ``live/points``: the
  decision's scored ``points`` (non-SSR methods);
- ``pairs/<j>/demo`` rr.Image, ``pairs/<j>/rematch`` rr.Arrows2D from a_d to a_rematch,
  ``pairs/<j>/a_d`` rr.Points2D;
- ``metrics/progress``, ``metrics/ccd`` (chosen pair), ``metrics/l2cd`` rr.Scalars;
- ``log`` rr.TextLog of decisions and steps; ``metadata`` rr.TextDocument (markdown).

Pixel coordinates are pixel centres: x = col + 0.5, y = row + 0.5. Everything is on the
sequence timeline ``step``. With ``--save`` the .rrd is written headless with the blueprint
(trials side by side); without, a viewer is spawned.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ssr.record import RecordError, TrialRecord, pair_label, read_trial

APP_ID = "ssr_view"
CHOSEN_RGB = (255, 200, 0)
NORMAL_RGB = (70, 150, 255)
POINTS_RGB = (255, 60, 200)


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


def trial_keys(trials: Sequence[TrialRecord]) -> list[int]:
    """The k of ``/trial_<k>/``: the metadata trial index when all are distinct ints, else file order."""
    ids = [t.metadata.get("trial", {}).get("trial") for t in trials]
    if all(isinstance(i, int) and not isinstance(i, bool) for i in ids) and len(set(ids)) == len(ids):
        return ids
    return list(range(len(trials)))


def _xy(px: Sequence[int]) -> list[float]:
    """[row, col] -> [x, y] pixel centre."""
    return [float(px[1]) + 0.5, float(px[0]) + 0.5]


def _n_pairs(trial: TrialRecord) -> int:
    return max((len(d.get("pairs") or []) for d in trial.decisions), default=0)


def _metadata_markdown(trial: TrialRecord) -> str:
    lines = [f"# {trial.path.name}", "", f"complete: **{trial.complete}**, messages: {trial.n_messages}"]
    if trial.error:
        lines += ["", f"> {trial.error}"]
    for title, body in [("summary", trial.summary), *trial.metadata.items()]:
        lines += ["", f"## {title}", "", "```json", json.dumps(body, indent=2), "```"]
    return "\n".join(lines)


def _log_decision(rec: rr.RecordingStream, p: str, d: dict, demos: dict, n_pairs: int, radius: float) -> None:
    pairs, chosen = d.get("pairs") or [], d.get("chosen")
    hot = [chosen is not None and k == chosen for k in range(len(pairs))]
    colors = [CHOSEN_RGB if h else NORMAL_RGB for h in hot]
    labels = [pair_label(pair) for pair in pairs]
    if pairs:
        rec.log(f"{p}/live/candidates", rr.Points2D([_xy(q["a_l_px"]) for q in pairs], colors=colors, labels=labels,
                                                    radii=[2 * radius if h else radius for h in hot]))
    else:
        rec.log(f"{p}/live/candidates", rr.Clear(recursive=False))
    points = d.get("points") or []
    if points:
        rec.log(f"{p}/live/points", rr.Points2D(
            [_xy(q["px"]) for q in points], colors=[POINTS_RGB] * len(points), radii=radius,
            labels=[f"{q.get('label') or ''} {q['score']:.3f}" if q.get("score") is not None else str(q.get("label") or "")
                    for q in points]))
    else:
        rec.log(f"{p}/live/points", rr.Clear(recursive=False))
    for k in range(n_pairs):
        base = f"{p}/pairs/{k}"
        if k >= len(pairs):
            rec.log(base, rr.Clear(recursive=True))
            continue
        pair, step = pairs[k], d["step"]
        demo = demos.get(f"/pairs/{k}/demo_color", {}).get(step)
        rec.log(f"{base}/demo", rr.Image(demo) if demo is not None else rr.Clear(recursive=False))
        rec.log(f"{base}/a_d", rr.Points2D([_xy(pair["a_d_px"])], colors=[colors[k]], radii=radius))
        if pair.get("a_rematch_px") is not None:
            origin = np.array(_xy(pair["a_d_px"]))
            vector = np.array(_xy(pair["a_rematch_px"])) - origin
            rec.log(f"{base}/rematch", rr.Arrows2D(origins=[origin], vectors=[vector], colors=[colors[k]],
                                                   labels=[labels[k]], radii=radius / (1 if hot[k] else 2)))
        else:
            rec.log(f"{base}/rematch", rr.Clear(recursive=False))
    if chosen is not None and pairs:
        for key in ("ccd", "l2cd"):
            if pairs[chosen].get(key) is not None:
                rec.log(f"{p}/metrics/{key}", rr.Scalars(pairs[chosen][key]))
    rest = {k: v for k, v in d.items() if k not in ("pairs", "points", "step")}
    head = f"chosen {labels[chosen]}" if chosen is not None and pairs else f"{len(points)} scored points"
    rec.log(f"{p}/log", rr.TextLog(f"step {d['step']} decision: {head}; {json.dumps(rest)[:400]}",
                                   level=rr.TextLogLevel.DEBUG))


def _log_step(rec: rr.RecordingStream, p: str, s: dict) -> None:
    progress = s.get("progress_after", s.get("progress_before"))
    if progress is not None:
        rec.log(f"{p}/metrics/progress", rr.Scalars(progress))
    fields = {k: v for k, v in s.items() if k not in ("step", "timings")}
    level = rr.TextLogLevel.WARN if s.get("reversal") else rr.TextLogLevel.INFO
    rec.log(f"{p}/log", rr.TextLog(f"step {s['step']}: {json.dumps(fields)[:400]}", level=level))


def log_trial(rec: rr.RecordingStream, trial: TrialRecord, prefix: str) -> None:
    """Log one trial under ``prefix`` (e.g. "/trial_3") on the ``step`` timeline."""
    rec.log(f"{prefix}/metadata", rr.TextDocument(_metadata_markdown(trial), media_type=rr.MediaType.MARKDOWN),
            static=True)
    color, height = trial.images.get("/live/color", {}), trial.images.get("/live/depth", {})
    px = next(iter(color.values())).shape[1] if color else 64
    radius = max(0.5, px / 60)
    decisions = {d["step"]: d for d in trial.decisions}
    steps = {s["step"]: s for s in trial.steps}
    n_pairs = _n_pairs(trial)
    for step in sorted(set(color) | set(height) | set(decisions) | set(steps)):
        rec.set_time("step", sequence=step)
        if step in color:
            rec.log(f"{prefix}/live/color", rr.Image(color[step]))
        if step in height:
            rec.log(f"{prefix}/height", rr.DepthImage(height[step], meter=1.0, colormap="viridis"))
        if step in decisions:
            _log_decision(rec, prefix, decisions[step], trial.images, n_pairs, radius)
        if step in steps:
            _log_step(rec, prefix, steps[step])
    if trial.summary is not None:
        rec.set_time("step", sequence=max([*steps, *decisions, *color, -1]) + 1)
        rec.log(f"{prefix}/log", rr.TextLog(f"summary: {json.dumps(trial.summary)[:600]}", level=rr.TextLogLevel.INFO))


def blueprint(trials: Sequence[tuple[str, int]]) -> rrb.Blueprint:
    """Trials side by side: for each (prefix, n_pairs) a Vertical of the live + height views, a
    Grid of the pair views, the metrics time series and a Tabs of text log and metadata."""
    columns = []
    for prefix, n_pairs in trials:
        parts = [rrb.Horizontal(rrb.Spatial2DView(origin=f"{prefix}/live", name=f"{prefix} live"),
                                rrb.Spatial2DView(origin=f"{prefix}/height", name="height"))]
        if n_pairs:
            parts.append(rrb.Grid(*[rrb.Spatial2DView(origin=f"{prefix}/pairs/{k}", name=f"pair {k}")
                                    for k in range(n_pairs)]))
        parts.append(rrb.TimeSeriesView(origin=f"{prefix}/metrics", name="progress / CCD"))
        parts.append(rrb.Tabs(rrb.TextLogView(origin=f"{prefix}/log", name="log"),
                              rrb.TextDocumentView(origin=f"{prefix}/metadata", name="metadata")))
        columns.append(rrb.Vertical(*parts, name=prefix.strip("/")))
    return rrb.Blueprint(rrb.Horizontal(*columns), collapse_panels=False)


def _log_all(rec: rr.RecordingStream, trials: Sequence[TrialRecord]) -> None:
    for k, trial in zip(trial_keys(trials), trials):
        log_trial(rec, trial, f"/trial_{k}")


def _prepare(paths: Sequence[str | Path]) -> tuple[list[TrialRecord], rrb.Blueprint]:
    if not paths:
        raise ValueError("no trial files given")
    trials = load(paths)
    bp = blueprint([(f"/trial_{k}", _n_pairs(t)) for k, t in zip(trial_keys(trials), trials)])
    return trials, bp


def convert(paths: Sequence[str | Path], rrd_path: str | Path) -> Path:
    """Write the trials in ``paths`` to ``rrd_path`` (with the blueprint), headless. Returns the path."""
    trials, bp = _prepare(paths)
    rec = rr.RecordingStream(APP_ID)
    rec.save(rrd_path, default_blueprint=bp)
    try:
        _log_all(rec, trials)
        rec.flush()
    finally:
        rec.disconnect()
    return Path(rrd_path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ssr.view", description=__doc__.split("\n")[0])
    ap.add_argument("trials", nargs="+", help="trial .mcap files")
    ap.add_argument("--save", metavar="OUT.rrd", help="write an .rrd instead of spawning the viewer")
    args = ap.parse_args(argv)
    if args.save:
        print(convert(args.trials, args.save))
        return 0
    trials, bp = _prepare(args.trials)
    rec = rr.RecordingStream(APP_ID)
    rec.spawn(default_blueprint=bp)
    _log_all(rec, trials)
    rec.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
