"""Geometry of the Fig. 5 rematch view (paper Fig. 5 and 7, Alg. 2), shared by the Rerun view
(:mod:`ssr.viz.rerun`) and the trial videos (:mod:`ssr.viz.video`). Pure numpy: no drawing here.

One decision and one policy-demo pair live in one 2D space of image coordinates: x to the right
(heightmap column), y down (heightmap row), one unit per heightmap pixel; the centre of pixel
(row, col) is (col + 0.5, row + 0.5). The pair's demo frame sits at x in [0, px), the live frame
beside it at x in [px + gap, 2 px + gap), both at y in [0, px):

- ``a_d``: the target demo action, on the demo frame;
- ``match``: the arrow a_d -> a_l, across to the live frame (Alg. 2 line 4, the L2CD match);
- ``rematch``: the arrow a_l -> a_rematch, back in the demo frame (Alg. 2 line 10);
- ``ccd``: the segment a_d -> a_rematch in the demo frame, whose metric length is the CCD
  (Alg. 2 line 11, metres). When a_rematch is a_d (CCD 0) it has no length and is drawn as a
  ring of radius ``RING_PX`` around a_d instead, so it never vanishes as a dot.

L2CD pairs carry no rematch: only a_d and the match arrow. :func:`steps` joins a record's
channels by step into the inputs of one frame of the view.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

RING_PX = 2.5       # ring radius in heightmap pixels
RING_POINTS = 24    # points on a ring (the strip closes on itself: RING_POINTS + 1 vertices)


def centre(px_rc: Sequence[int]) -> np.ndarray:
    """[row, col] -> (2,) [x, y] of the pixel centre."""
    return np.array([float(px_rc[1]) + 0.5, float(px_rc[0]) + 0.5])


ARROW_BOW = 0.06    # match and rematch arrows bend this fraction of their length to their left


def bowed(a: np.ndarray, b: np.ndarray, bow: float = ARROW_BOW, n: int = 24) -> np.ndarray:
    """(n, 2) points of a quadratic curve a -> b whose middle sits ``bow`` x its length to the
    left of the chord, end points exact. The match (a_d -> a_l) and rematch (a_l -> a_rematch)
    arrows often run along one line in opposite directions: bowed to their own left, they bend to
    opposite sides and stay apart (the videos and the Rerun view draw them so)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    v = b - a
    length = float(np.hypot(*v))
    if length < 1e-9:
        return np.repeat(a[None], n, axis=0)
    left = np.array([v[1], -v[0]]) / length
    ctrl = (a + b) / 2 + 2 * bow * length * left
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 2 * a + 2 * (1 - t) * t * ctrl + t ** 2 * b


def ring(c: np.ndarray, radius: float = RING_PX, n: int = RING_POINTS) -> np.ndarray:
    """(n + 1, 2) closed polyline on the circle of ``radius`` around ``c`` (first point repeated)."""
    t = np.linspace(0.0, 2 * np.pi, n + 1)
    return np.stack([c[0] + radius * np.cos(t), c[1] + radius * np.sin(t)], axis=-1)


@dataclass(frozen=True)
class Layout:
    """Demo frame at x = 0, live frame at x = px + gap (both px x px)."""

    px: int
    gap: int

    def __post_init__(self):
        if self.px < 1 or self.gap < 0:
            raise ValueError(f"Layout needs px >= 1 and gap >= 0, got px={self.px}, gap={self.gap}")

    @classmethod
    def for_px(cls, px: int) -> "Layout":
        """The default gap: px / 8, at least 2 pixels."""
        return cls(int(px), max(2, int(px) // 8))

    @property
    def live_x0(self) -> int:
        return self.px + self.gap

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the whole space."""
        return 2 * self.px + self.gap, self.px

    def demo(self, px_rc: Sequence[int]) -> np.ndarray:
        return centre(px_rc)

    def live(self, px_rc: Sequence[int]) -> np.ndarray:
        return centre(px_rc) + np.array([self.live_x0, 0.0])


def _finite(v: Any) -> float | None:
    return float(v) if v is not None and math.isfinite(float(v)) else None


@dataclass(frozen=True)
class PairMarks:
    """Everything drawn for one pair, in :class:`Layout` coordinates.

    a_d, a_l: (2,); a_rematch: (2,) or None; match / rematch: (origin (2,), vector (2,)) arrows
    (rematch None without a rematch); ccd_segment: (2, 2) a_d -> a_rematch, or None; ccd_ring:
    (RING_POINTS + 1, 2) when a_rematch == a_d, else None; ccd_m / l2cd / delta: the pair's
    numbers (None when absent); rank: 1 for the smallest delta (the selection rule's order).
    """

    label: str
    a_d: np.ndarray
    a_l: np.ndarray
    a_rematch: np.ndarray | None
    match: tuple[np.ndarray, np.ndarray]
    rematch: tuple[np.ndarray, np.ndarray] | None
    ccd_segment: np.ndarray | None
    ccd_ring: np.ndarray | None
    ccd_m: float | None
    l2cd: float | None
    delta: float | None
    chosen: bool = False
    rank: int | None = None

    @property
    def ccd_text(self) -> str:
        return "CCD n/a" if self.ccd_m is None else f"CCD {self.ccd_m:.3f} m"

    @property
    def score_text(self) -> str:
        """E.g. ``CCD 0.007 m, L2CD 2.91, #2``: the numbers the selection compared."""
        parts = [self.ccd_text] if self.ccd_m is not None or self.a_rematch is not None else []
        if self.l2cd is not None:
            parts.append(f"L2CD {self.l2cd:.3g}")
        if self.rank is not None:
            parts.append(f"#{self.rank}")
        return ", ".join(parts)


def pair_marks(pair: Mapping[str, Any], layout: Layout, chosen: bool = False, rank: int | None = None) -> PairMarks:
    """The marks of one decision pair (keys a_d_px, a_l_px, a_rematch_px, ccd, l2cd, delta,
    policy, demo as in the decision record)."""
    a_d, a_l = layout.demo(pair["a_d_px"]), layout.live(pair["a_l_px"])
    a_r = None if pair.get("a_rematch_px") is None else layout.demo(pair["a_rematch_px"])
    rematch = seg = rg = None
    if a_r is not None:
        rematch = (a_l, a_r - a_l)
        if np.array_equal(a_r, a_d):
            rg = ring(a_d)
        else:
            seg = np.stack([a_d, a_r])
    label = f"{pair.get('policy', '?')}/demo{pair.get('demo', '?')}"
    return PairMarks(label=label, a_d=a_d, a_l=a_l, a_rematch=a_r, match=(a_d, a_l - a_d), rematch=rematch,
                     ccd_segment=seg, ccd_ring=rg, ccd_m=_finite(pair.get("ccd")), l2cd=_finite(pair.get("l2cd")),
                     delta=_finite(pair.get("delta", pair.get("ccd"))), chosen=chosen, rank=rank)


def ranks(pairs: Sequence[Mapping[str, Any]]) -> list[int | None]:
    """1-based rank of each pair by delta (ties: the earlier pair first, as the selection does);
    None for pairs without a finite delta (or CCD, for records without delta)."""
    d = [_finite(p.get("delta", p.get("ccd"))) for p in pairs]
    order = sorted((v, k) for k, v in enumerate(d) if v is not None)
    out: list[int | None] = [None] * len(pairs)
    for r, (_, k) in enumerate(order, start=1):
        out[k] = r
    return out


def decision_marks(decision: Mapping[str, Any], layout: Layout) -> list[PairMarks]:
    """PairMarks of every pair of a decision, the chosen one flagged, each ranked."""
    pairs = list(decision.get("pairs") or [])
    chosen = decision.get("chosen")
    rk = ranks(pairs)
    return [pair_marks(p, layout, chosen=chosen is not None and k == int(chosen), rank=rk[k])
            for k, p in enumerate(pairs)]


def action_jaw(action: Mapping[str, Any], n_rotations: int | None,
               length_px: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The executed action in image coordinates: its pixel centre (2,) and, when the number of
    rotations is known, the (2, 2) jaw line of ``length_px`` through it along the gripper yaw
    2 pi rot / R (jaws close along the gripper's x; image x = world x, image y = world y)."""
    c = centre([action["row"], action["col"]])
    if not n_rotations:
        return c, None
    yaw = 2 * np.pi * int(action["rot"]) / int(n_rotations)
    d = 0.5 * length_px * np.array([np.cos(yaw), np.sin(yaw)])
    return c, np.stack([c - d, c + d])


# ------------------------------------------------------------------------------ joining a record


@dataclass
class StepView:
    """One step of a trial, joined from its channels: the inputs of one frame of the view.

    color (px, px, 3) uint8 and height (px, px) float32 m: the live frame before the action;
    after: the colour frame after it (None at the end of a truncated record); decision / record:
    the /decision and /step JSON (None when absent); demos: {pair index: (px, px, 3) uint8};
    scene: the /scene SceneUpdate logged with the observation, or None.
    """

    step: int
    color: np.ndarray | None = None
    height: np.ndarray | None = None
    after: np.ndarray | None = None
    decision: dict | None = None
    record: dict | None = None
    demos: dict[int, np.ndarray] = field(default_factory=dict)
    scene: Any = None

    @property
    def pairs(self) -> list[dict]:
        return list((self.decision or {}).get("pairs") or [])


def steps(trial) -> list[StepView]:
    """One StepView per step of an :class:`ssr.records.TrialRecord` that has a step record or a
    decision (so a complete trial gives exactly ``len(trial.steps)``), in step order."""
    color, height = trial.images.get("/live/color", {}), trial.images.get("/live/depth", {})
    scene = trial.annotations.get("/scene", {})
    decisions = {d["step"]: d for d in trial.decisions}
    records = {s["step"]: s for s in trial.steps}
    out = []
    for s in sorted(set(decisions) | set(records)):
        d = decisions.get(s)
        demos = {}
        for k, _ in enumerate((d or {}).get("pairs") or []):
            img = trial.images.get(f"/pairs/{k}/demo_color", {}).get(s)
            if img is not None:
                demos[k] = img
        out.append(StepView(step=s, color=color.get(s), height=height.get(s), after=color.get(s + 1), decision=d,
                            record=records.get(s), demos=demos, scene=scene.get(s)))
    return out


def world_value(trial, key: str) -> Any:
    """``config.profile.world.<key>`` of a record's metadata (e.g. n_rotations), or None."""
    cfg = trial.metadata.get("config") or {}
    world = (cfg.get("profile") or {}).get("world") or cfg.get("world") or {}
    return world.get(key) if isinstance(world, Mapping) else None
