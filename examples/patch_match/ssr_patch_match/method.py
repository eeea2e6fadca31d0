"""Demo patch matching: at each step, take the demo's action for the current progress and
primitive, and move it to where the live depth heightmap looks most like the demo's around it.

A transfer method with no learned parts (like SSR, it assumes the current progress is known):
the demo action a_d's depth patch (``patch_px`` square, metres) is compared with every patch of
the live heightmap by the sum of squared differences (one FFT correlation), and the live action
is the best-matching pixel with a_d's rotation. Its decision record lists the five best
candidates under ``points``, which the Rerun view and the videos draw on the live image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import fftconvolve

from ssr.core.types import Action, Observation
from ssr.methods.options import MethodOptions


@dataclass
class PatchMatchOptions(MethodOptions):
    patch_px: int = 9   # side of the compared depth patch, in heightmap pixels (odd)
    demo: int = 0       # which of the fold's demos to act from

    def check(self) -> None:   # called before any job starts: a bad value is one line
        if self.patch_px < 1 or self.patch_px % 2 == 0:
            raise ValueError(f"method.options.patch_px={self.patch_px}: give an odd number of pixels >= 1")
        if self.demo < 0:
            raise ValueError(f"method.options.demo={self.demo}: demos are numbered from 0")


def build(fold: str, profile, env_cfg, policy_seed: int, options: PatchMatchOptions) -> "PatchMatchPolicy":
    """The builder the harness calls (``ssr.methods.lookup``): one policy per fold."""
    from ssr.records.demos import DemoError, load_demos

    demos = load_demos(fold, profile.name, profile.eval.n_demos, px=profile.world.heightmap_px)
    if options.demo >= len(demos):   # DemoError: the harness reports it as one line
        raise DemoError(f"method.options.demo={options.demo}: profile {profile.name} has demos 0..{len(demos) - 1}")
    return PatchMatchPolicy(demos[options.demo], options.demo, options.patch_px)


build.learned = False   # no checkpoints: one run serves every policy_seed


def ssd_map(live: np.ndarray, patch: np.ndarray) -> np.ndarray:
    """Sum of squared differences between ``patch`` (k, k) and every k x k window of ``live``
    (px, px), zero-padded at the edges: (px, px), in m^2, centred on each window."""
    k = patch.shape[0]
    padded = np.pad(live, k // 2)
    ones = np.ones_like(patch)
    sq = fftconvolve(padded ** 2, ones, mode="valid")
    cross = fftconvolve(padded, patch[::-1, ::-1], mode="valid")
    return np.maximum(sq - 2 * cross + float((patch ** 2).sum()), 0.0)


class PatchMatchPolicy:
    """``ssr.methods.protocol.Policy`` over one demo."""

    method = "patch_match"
    train_steps = 0
    checkpoint_hashes: dict = {}

    def __init__(self, demo, index: int, patch_px: int):
        self.demo, self.index, self.k = demo, index, patch_px

    @property
    def annotated_actions(self) -> int:
        return self.demo.annotated_actions

    @property
    def demo_hashes(self) -> dict[str, str]:
        return {f"demo-{self.demo.task}-{self.index}": self.demo.sha256}

    def reset(self, trial_info: dict) -> None:
        pass

    def act(self, obs: Observation) -> tuple[Action, dict]:
        step = self.demo.step_at(obs.progress, obs.primitive)
        a_d, h = step.action, self.k // 2
        demo_height = np.pad(step.depth[..., 0], h)
        patch = demo_height[a_d.row:a_d.row + self.k, a_d.col:a_d.col + self.k]
        scores = ssd_map(obs.depth[..., 0].astype(np.float64), patch.astype(np.float64))
        best = np.argsort(scores, axis=None, kind="stable")[:5]
        rows, cols = np.unravel_index(best, scores.shape)
        action = Action(obs.primitive, a_d.rot, int(rows[0]), int(cols[0]))
        points = [{"px": [int(r), int(c)], "label": f"#{i + 1}", "score": float(scores[r, c])}
                  for i, (r, c) in enumerate(zip(rows, cols))]
        return action, {"method": self.method, "points": points, "a_d_px": [a_d.row, a_d.col]}
