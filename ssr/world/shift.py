"""Perturbations for ``env=shifted``: a sim-to-real PROXY, not a real cell.

Each perturbation and its default size is in ``conf/env/shifted.yaml``. Per-trial quantities
(block sizes and frictions, camera offset, lighting gain and colour shift) are drawn once from
the trial's seed; per-image noise (depth noise, missing pixels) is drawn from (seed, action
index), so a trial is still reproducible. With the nominal ``sim`` config every method here
is the identity.
"""
from __future__ import annotations

import numpy as np

from ssr.core.config import EnvCfg

N_BLOCKS = 4


class Perturbation:
    def __init__(self, cfg: EnvCfg, rng: np.random.Generator):
        self.cfg = cfg
        self._size = rng.uniform(-cfg.block_size_spread_m, cfg.block_size_spread_m, N_BLOCKS)
        self._friction = rng.uniform(1 - cfg.friction_spread, 1 + cfg.friction_spread, N_BLOCKS)
        r, a = cfg.camera_offset_m * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        self.camera_offset = (r * np.cos(a), r * np.sin(a))
        self._gain = rng.uniform(1 - cfg.color_gain_spread, 1 + cfg.color_gain_spread)
        self._shift = rng.normal(0.0, cfg.color_shift, 3) if cfg.color_shift > 0 else np.zeros(3)

    def block_size_delta(self, i: int) -> float:
        return float(self._size[i])

    def friction_scale(self, i: int) -> float:
        return float(self._friction[i])

    def apply_to_images(self, color: np.ndarray, height: np.ndarray, seed: int, index: int):
        """Return perturbed copies of color (px,px,3) uint8 and height (px,px) float32 metres."""
        c = self.cfg
        if c.color_gain_spread > 0 or c.color_shift > 0:
            color = np.clip(color.astype(np.float32) * self._gain + self._shift, 0, 255).astype(np.uint8)
        if c.depth_noise_m > 0 or c.depth_dropout > 0:
            rng = np.random.default_rng([seed, 2, index])
            height = height + rng.normal(0.0, c.depth_noise_m, height.shape).astype(np.float32)
            height[rng.uniform(size=height.shape) < c.depth_dropout] = 0.0
            height = np.clip(height, 0.0, None).astype(np.float32)
        return color, height
