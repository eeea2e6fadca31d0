"""Trial videos: one mp4 frame per step (``python -m ssr.view TRIAL.mcap --video OUT.mp4``).

Each frame (RGB, drawn with Pillow, encoded H.264 with PyAV's bundled ffmpeg) shows, left to
right along the top: the Fig. 5 view of the chosen pair (demo frame | live frame with a_d, the
match arrow a_d -> a_l, the rematch arrow a_l -> a_rematch and the CCD segment or ring, see
:mod:`ssr.viz.fig5`), the live colour and height heightmaps with the executed action (a point and
the jaw line along the gripper yaw), and the colour frame after the action; beneath, every pair
of the decision as a small demo | live view with its score (CCD, L2CD, rank), the chosen one
framed. A title line names the trial, step, action and progress. Heightmap pixels are scaled up
by an integer factor (about 256 screen pixels per frame); heights use viridis from 0 to the
trial's highest point.
"""
from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path
from typing import Sequence

import av
import numpy as np
from matplotlib import colormaps
from PIL import Image, ImageDraw, ImageFont

from ssr.core.geometry import resolution
from ssr.viz.fig5 import (
    ARROW_BOW,
    Layout,
    PairMarks,
    StepView,
    action_jaw,
    bowed,
    decision_marks,
    steps,
    world_value,
)
from ssr.viz.palette import A_D_RGB, ACTION_RGB, BG, DIM, FG, MATCH_RGB, POINTS_RGB, REMATCH_RGB

PAD = 10


def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def _scale_for(px: int) -> int:
    return max(1, round(256 / px))


def _heat(height: np.ndarray, vmax: float) -> np.ndarray:
    lut = (colormaps["viridis"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)
    idx = np.clip(height / max(vmax, 1e-6) * 255, 0, 255).astype(np.uint8)
    return lut[idx]


def _up(img: np.ndarray | None, s: int, px: int) -> Image.Image:
    if img is None:
        return Image.new("RGB", (px * s, px * s), (60, 60, 60))
    return Image.fromarray(np.ascontiguousarray(img)).resize((img.shape[1] * s, img.shape[0] * s), Image.NEAREST)


def _arrow(d: ImageDraw.ImageDraw, a: np.ndarray, b: np.ndarray, colour, width: int, bow: float = 0.0) -> None:
    """An arrow a -> b, bent by ``bow`` (``ssr.viz.fig5.bowed``)."""
    if float(np.hypot(*(b - a))) < 1e-6:
        return
    pts = bowed(a, b, bow)
    d.line([tuple(q) for q in pts], fill=colour, width=width, joint="curve")
    tip = pts[-1] - pts[-3]
    u = tip / max(float(np.hypot(*tip)), 1e-6)
    w = np.array([-u[1], u[0]])
    head = max(7.0, 3.0 * width)
    d.polygon([tuple(b), tuple(b - head * u + 0.5 * head * w), tuple(b - head * u - 0.5 * head * w)], fill=colour)


def _marks(d: ImageDraw.ImageDraw, m: PairMarks, origin: np.ndarray, s: float, width: int) -> None:
    """Draw a pair's marks (layout coordinates scaled by s, shifted to origin)."""
    P = lambda q: origin + s * np.asarray(q)  # noqa: E731
    _arrow(d, P(m.match[0]), P(m.match[0] + m.match[1]), MATCH_RGB[m.chosen], width, bow=ARROW_BOW)
    if m.rematch is not None:
        _arrow(d, P(m.rematch[0]), P(m.rematch[0] + m.rematch[1]), REMATCH_RGB[m.chosen], width, bow=ARROW_BOW)
        strip = m.ccd_ring if m.ccd_ring is not None else m.ccd_segment
        d.line([tuple(P(q)) for q in strip], fill=REMATCH_RGB[m.chosen], width=max(1, width - 1))
    r = max(2.0, 1.2 * width)
    for q, c in ((m.a_d, A_D_RGB), (m.a_l, MATCH_RGB[m.chosen])):
        x, y = P(q)
        d.ellipse([x - r, y - r, x + r, y + r], fill=c, outline=(0, 0, 0))


def _pair_panel(canvas: Image.Image, at: tuple[int, int], m: PairMarks | None, demo, live, lay: Layout, s: int,
                width: int) -> None:
    x0, y0 = at
    canvas.paste(_up(demo, s, lay.px), (x0, y0))
    canvas.paste(_up(live, s, lay.px), (x0 + lay.live_x0 * s, y0))
    if m is not None:
        _marks(ImageDraw.Draw(canvas), m, np.array([x0, y0], float), s, width)


def _action_overlay(canvas: Image.Image, at: tuple[int, int], action, n_rot, length_px: float, s: int) -> None:
    if not isinstance(action, dict) or not {"row", "col", "rot"} <= set(action):
        return
    d = ImageDraw.Draw(canvas)
    c, jaw = action_jaw(action, n_rot, length_px)
    o = np.array(at, float)
    if jaw is not None:
        d.line([tuple(o + s * q) for q in jaw], fill=ACTION_RGB, width=max(2, s // 2 + 1))
    x, y = o + s * c
    r = max(3, s)
    d.ellipse([x - r, y - r, x + r, y + r], outline=ACTION_RGB, width=2)


def _title(sv: StepView, name: str, n_steps: int, chosen: PairMarks | None) -> str:
    rec = sv.record or {}
    a = rec.get("action") or {}
    act = f"{a.get('primitive', '?')} rot {a.get('rot')} (row {a.get('row')}, col {a.get('col')})" if a else "no action"
    prog = f"progress {rec.get('progress_before')} -> {rec.get('progress_after')}" if rec else ""
    pick = f"chosen {chosen.label}: {chosen.score_text}" if chosen is not None else ""
    end = f"end: {rec['end_reason']}" if rec.get("end_reason") else ""
    return "   ".join(t for t in (f"{name}  step {sv.step} ({sv.step + 1} of {n_steps})", act, prog, pick, end) if t)


class FrameRenderer:
    """Draws the frames of one trial; all frames have the same size (even, for yuv420p)."""

    def __init__(self, px: int, n_pairs: int, n_rotations: int | None, block_size_m: float | None, vmax: float,
                 name: str):
        self.px, self.n_pairs, self.n_rot, self.vmax, self.name = px, n_pairs, n_rotations, vmax, name
        self.s = _scale_for(px)
        self.lay = Layout.for_px(px)
        self.jaw_px = (block_size_m or 0.05) / resolution(px)
        self.small = max(1, self.s // 2)
        P = px * self.s
        self.f_title, self.f_cap, self.f_small = _font(16), _font(14), _font(12)
        self.top_y = PAD + 26
        self.cap_h = 32      # two lines of small text under each grid cell
        self.fig5_w = self.lay.size[0] * self.s
        self.cols = [PAD, PAD + self.fig5_w + 2 * PAD]
        for _ in range(2):
            self.cols.append(self.cols[-1] + P + PAD)
        top_w = self.cols[-1] + P + PAD
        self.cell_w = self.lay.size[0] * self.small + PAD
        self.grid_cols = max(1, (top_w - PAD) // self.cell_w)
        self.cell_h = px * self.small + self.cap_h + 4
        rows = -(-n_pairs // self.grid_cols) if n_pairs else 0
        self.grid_y = self.top_y + P + 2 * 18 + PAD + 18
        h = self.grid_y + rows * self.cell_h + PAD
        self.size = (top_w + top_w % 2, h + h % 2)

    def render(self, sv: StepView, n_steps: int) -> np.ndarray:
        """(H, W, 3) uint8 frame for one step."""
        img = Image.new("RGB", self.size, BG)
        d = ImageDraw.Draw(img)
        s, P, lay = self.s, self.px * self.s, self.lay
        marks = decision_marks({**(sv.decision or {}), "pairs": sv.pairs}, lay) if sv.pairs else []
        chosen = next((m for m in marks if m.chosen), None)
        d.text((PAD, PAD), _title(sv, self.name, n_steps, chosen), fill=FG, font=self.f_title)
        y, cy = self.top_y, self.top_y + P + 3
        k = next((i for i, m in enumerate(marks) if m.chosen), None)
        _pair_panel(img, (self.cols[0], y), chosen, sv.demos.get(k) if k is not None else None, sv.color, lay, s,
                    max(2, s // 2 + 1))
        cap = f"Fig. 5: demo | live   {chosen.label}   {chosen.ccd_text}" if chosen else "Fig. 5: no policy-demo pairs"
        d.text((self.cols[0], cy), cap, fill=FG, font=self.f_cap)
        x = self.cols[0]
        legend = (("o a_d", A_D_RGB), ("a_d -> a_l (match)", MATCH_RGB[True]),
                  ("a_l -> a_rematch (rematch)", REMATCH_RGB[True]), ("CCD = |a_d - a_rematch|, ring if 0", DIM))
        for text, colour in () if chosen is None else legend:
            d.text((x, cy + 18), text, fill=colour, font=self.f_small)
            x += int(d.textlength(text, font=self.f_small)) + 12
        action = (sv.record or {}).get("action")
        img.paste(_up(sv.color, s, self.px), (self.cols[1], y))
        for q in (sv.decision or {}).get("points") or []:       # non-SSR methods' scored points
            if q.get("px") is not None:
                px_, py_ = self.cols[1] + s * (q["px"][1] + 0.5), y + s * (q["px"][0] + 0.5)
                d.ellipse([px_ - 3, py_ - 3, px_ + 3, py_ + 3], fill=POINTS_RGB)
        _action_overlay(img, (self.cols[1], y), action, self.n_rot, self.jaw_px, s)
        d.text((self.cols[1], cy), "live colour + action", fill=FG, font=self.f_cap)
        img.paste(_up(None if sv.height is None else _heat(sv.height, self.vmax), s, self.px), (self.cols[2], y))
        _action_overlay(img, (self.cols[2], y), action, self.n_rot, self.jaw_px, s)
        d.text((self.cols[2], cy), f"live height 0-{self.vmax:.2f} m", fill=FG, font=self.f_cap)
        img.paste(_up(sv.after, s, self.px), (self.cols[3], y))
        d.text((self.cols[3], cy), "after the action", fill=FG, font=self.f_cap)
        if marks:
            d.text((PAD, self.grid_y - 18),
                   "every policy-demo pair (demo | live) with its score: CCD, L2CD, rank (#1 is chosen)",
                   fill=DIM, font=self.f_cap)
        for i, m in enumerate(marks):
            gx = PAD + (i % self.grid_cols) * self.cell_w
            gy = self.grid_y + (i // self.grid_cols) * self.cell_h
            _pair_panel(img, (gx, gy), m, sv.demos.get(i), sv.color, lay, self.small, max(1, self.small // 2 + 1))
            if m.chosen:
                d.rectangle([gx - 3, gy - 3, gx + lay.size[0] * self.small + 2, gy + self.px * self.small + 2],
                            outline=MATCH_RGB[False], width=2)
            for j, text in enumerate((m.label + (" (chosen)" if m.chosen else ""), m.score_text)):
                d.text((gx, gy + self.px * self.small + 3 + 14 * j), text, fill=FG if m.chosen else DIM,
                       font=self.f_small)
        return np.asarray(img)


def trial_frames(trial) -> tuple[list[np.ndarray], FrameRenderer | None]:
    """The frames of a read trial (one per step, :func:`ssr.viz.fig5.steps`)."""
    views = steps(trial)
    if not views:
        return [], None
    colour = trial.images.get("/live/color", {})
    px = next(iter(colour.values())).shape[1] if colour else next(iter(views[0].demos.values())).shape[1]
    heights = [h for h in trial.images.get("/live/depth", {}).values()]
    vmax = max(0.1, max((float(np.max(h)) for h in heights), default=0.1))
    meta = {**trial.metadata.get("trial", {}), **(trial.summary or {})}
    name = f"{meta.get('method', '?')} {meta.get('fold', meta.get('task', '?'))} trial {meta.get('trial', '?')}"
    r = FrameRenderer(px, max(len(v.pairs) for v in views), world_value(trial, "n_rotations"),
                      world_value(trial, "block_size_m"), vmax, name)
    return [r.render(v, len(views)) for v in views], r


def encode(frames: Sequence[np.ndarray], mp4_path: str | Path, fps: float = 2.0) -> Path:
    """Write RGB frames (all (H, W, 3) uint8, H and W even) to an H.264 mp4 (mpeg4 where PyAV has
    no libx264), under a temporary name renamed when complete."""
    mp4_path = Path(mp4_path)
    if not frames:
        raise ValueError(f"{mp4_path}: no frames to write")
    h, w = frames[0].shape[:2]
    mp4_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = mp4_path.with_name(mp4_path.name + ".tmp.mp4")
    codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
    with av.open(str(tmp), "w") as box:
        st = box.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        if codec == "libx264":
            st.options = {"crf": "20", "preset": "veryfast"}
        for f in frames:
            for pkt in st.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                box.mux(pkt)
        for pkt in st.encode():
            box.mux(pkt)
    os.replace(tmp, mp4_path)
    return mp4_path


def write_trial_video(mcap_path: str | Path, mp4_path: str | Path, fps: float = 2.0) -> Path:
    """Read a trial record (recovering a truncated one) and write its video: one frame per step.
    Raises ValueError when the record has no steps. Returns ``mp4_path``."""
    from ssr.viz.rerun import load

    (trial,) = load([mcap_path])
    frames, _ = trial_frames(trial)
    if not frames:
        raise ValueError(f"{mcap_path}: the record has no steps to make a video of")
    return encode(frames, mp4_path, fps)


def write_frame_png(mcap_path: str | Path, png_path: str | Path, step: int = 0) -> Path:
    """One frame (the view of step ``step``) of a trial as a PNG: a thumbnail, or a figure."""
    from ssr.viz.rerun import load

    (trial,) = load([mcap_path])
    frames, _ = trial_frames(trial)
    views = steps(trial)
    at = [v.step for v in views]
    if step not in at:
        raise ValueError(f"{mcap_path}: no step {step} (it has steps {at[0]}..{at[-1]})" if at else
                         f"{mcap_path}: the record has no steps")
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frames[at.index(step)]).save(png_path, optimize=True)
    return png_path


def write_videos(files: Sequence[Path], out: str | Path, fps: float = 2.0,
                 roots: Sequence[str | Path] = ()) -> list[Path]:
    """``out`` ending in .mp4: the one trial in ``files`` to that file. Otherwise a folder: one
    mp4 per trial, at the record's path relative to the folder it was found under in ``roots``
    (else its file name), with .mp4 for .mcap."""
    out = Path(out)
    if out.suffix.lower() == ".mp4":
        if len(files) != 1:
            raise ValueError(f"--video {out}: {len(files)} trials match; give a folder to write one mp4 per trial")
        return [write_trial_video(files[0], out, fps)]
    dirs = [Path(r).resolve() for r in roots if Path(r).is_dir()]
    paths = []
    for f in files:
        rel = next((f.resolve().relative_to(d) for d in dirs if f.resolve().is_relative_to(d)), Path(f.name))
        paths.append(write_trial_video(f, out / rel.with_suffix(".mp4"), fps))
    return paths
