"""The original's change test (its ``detect_changes``; ``docs/original_protocol.md`` §7).

An action "changed" the scene when more than 300 of 224 x 224 heightmap pixels changed height by
between 0.01 and 0.3 m (kept as the same fraction of the map at other resolutions), or when it
was a successful grasp. It drives the two-step label's future term in training and the test
protocol's no-change cut-off (a trial ends after more than 10 consecutive no-change actions).
"""
from __future__ import annotations

import numpy as np

CHANGE_MIN_M, CHANGE_MAX_M = 0.01, 0.3
CHANGE_FRACTION = 300 / 224 ** 2


def changed_pixels(height_before: np.ndarray, height_after: np.ndarray) -> int:
    """Number of (px, px) heightmap pixels (metres) whose height changed by 0.01..0.3 m."""
    diff = np.abs(np.asarray(height_after, np.float32) - np.asarray(height_before, np.float32))
    return int(np.count_nonzero((diff > CHANGE_MIN_M) & (diff < CHANGE_MAX_M)))


def change_detected(height_before: np.ndarray, height_after: np.ndarray) -> bool:
    """True when more than ``CHANGE_FRACTION`` of the heightmap changed by 0.01..0.3 m."""
    return changed_pixels(height_before, height_after) > CHANGE_FRACTION * np.asarray(height_before).size
